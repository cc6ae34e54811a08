"""Pick-place costs and observers on hand-made states."""

from __future__ import annotations

import math

import numpy as np
import pytest
from m3p2i_aip.core.types import CostSpec, EnvState, SensorLayout, Trajectory
from m3p2i_aip.scenarios.pick_place import costs, geometry, observer, scene
from m3p2i_aip.scenarios.pick_place.arm import HOME_Q, JOINT_LIMITS

DOWN = (0.0, 1.0, 0.0, 0.0)  # 180 deg about x: body z points down
IDENT = (1.0, 0.0, 0.0, 0.0)
DIMS = {
    "ee_pos": 3,
    "ee_quat": 4,
    "ee_zaxis": 3,
    "fingertip_left_pos": 3,
    "fingertip_right_pos": 3,
    "cube_a_pos": 3,
    "cube_a_quat": 4,
    "cube_b_pos": 3,
    "cube_b_quat": 4,
    "arm_elbow_pos": 3,
    "arm_wrist_pos": 3,
    "arm_flange_pos": 3,
}
# The elbow, wrist and flange 0.6 m above the grasp point unless a test moves them.
ARM_ABOVE = ((-0.3, 0.0, 0.6), (-0.1, 0.0, 0.6), (0.0, 0.0, 0.6))
LAYOUT: SensorLayout
_slices, _adr = {}, 0
for _n, _d in DIMS.items():
    _slices[_n] = slice(_adr, _adr + _d)
    _adr += _d
LAYOUT = SensorLayout(slices=_slices)


def state(
    ee: tuple[float, float, float] = (0.0, 0.0, 1.2),
    ee_z: tuple[float, float, float] = (0.0, 0.0, -1.0),
    gap: float = 0.08,
    a: tuple[float, float, float] = (0.0, 0.0, 1.025),
    a_quat: tuple[float, ...] = IDENT,
    b: tuple[float, float, float] = (0.0, 0.2, 1.025),
    b_quat: tuple[float, ...] = IDENT,
    ee_quat: tuple[float, ...] = DOWN,
    arm: tuple[tuple[float, float, float], ...] = ARM_ABOVE,
) -> dict[str, np.ndarray]:
    e = np.asarray(ee, float)
    elbow, wrist, flange = (e + np.asarray(p, float) for p in arm)
    return {
        "arm_elbow_pos": elbow,
        "arm_wrist_pos": wrist,
        "arm_flange_pos": flange,
        "ee_pos": e,
        "ee_quat": np.asarray(ee_quat, float),
        "ee_zaxis": np.asarray(ee_z, float),
        "fingertip_left_pos": e + [0, gap / 2, 0],
        "fingertip_right_pos": e - [0, gap / 2, 0],
        "cube_a_pos": np.asarray(a, float),
        "cube_a_quat": np.asarray(a_quat, float),
        "cube_b_pos": np.asarray(b, float),
        "cube_b_quat": np.asarray(b_quat, float),
    }


def traj(*states: dict[str, np.ndarray]) -> Trajectory:
    """K = len(states) samples, T = 2 identical steps each."""
    K, T = len(states), 2
    sensor = np.zeros((K, T, _adr))
    for k, s in enumerate(states):
        for n, v in s.items():
            sensor[k, :, LAYOUT.slices[n]] = v
    z = np.zeros((K, T, 1))
    q = np.broadcast_to(np.asarray(HOME_Q), (K, T, len(HOME_Q)))  # clear of every limit
    v = np.zeros((K, T, len(HOME_Q)))  # at rest: no joint-speed cost
    return Trajectory(qpos=q, qvel=v, ctrl=z, sensor=sensor, layout=LAYOUT, dt=0.01)


def no_collision(action: str, **params: object) -> costs.CostFn:
    return costs.build_cost(CostSpec(action, {**params, "collision": False}))


def yaw(a: float) -> tuple[float, ...]:
    return (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))


def test_reach_aligns_the_fingers_with_a_cube_face() -> None:
    w = costs.CostWeights()
    at = (0.0, 0.0, 1.025 + w.reach_offset)
    # DOWN turned about the world z: the fingers' closing axis (hand y) turns with it
    c, s_ = math.cos(math.pi / 8), math.sin(math.pi / 8)  # 45 degrees
    turned = (0.0, c, s_, 0.0)
    square = state(ee=at)
    skew = state(ee=at, ee_quat=turned)
    skew_cube = state(ee=at, ee_quat=turned, a_quat=yaw(math.pi / 4))  # the cube turned alike
    out = no_collision("reach", grasp="top")(traj(square, skew, skew_cube), EnvState())
    assert out[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert out[1, 0] == pytest.approx(w.face * (1 - math.cos(math.pi / 4)))
    assert out[2, 0] == pytest.approx(0.0, abs=1e-9)
    off = costs.build_cost(
        CostSpec("reach", {"grasp": "top", "collision": False}), costs.CostWeights(face=0.0)
    )
    assert off(traj(skew), EnvState())[0, 0] == pytest.approx(0.0, abs=1e-9)


def test_quat_y_axis_is_the_matrix_column() -> None:
    from m3p2i_aip.scenarios.rotations import quat_to_mat, quat_y_axis

    q = np.random.default_rng(1).normal(size=(5, 3, 4))  # unnormalised on purpose
    np.testing.assert_array_equal(quat_y_axis(q), quat_to_mat(q)[..., :, 1])
    assert quat_y_axis(np.array(yaw(math.pi / 2))) == pytest.approx([-1.0, 0.0, 0.0])


def test_row_norm_is_numpy_norm_bit_for_bit() -> None:
    from m3p2i_aip.scenarios.rotations import row_norm

    rng = np.random.default_rng(2)
    for d in (1, 2, 3, 4, 7):
        # strided, as the rollout batches are, and over several magnitudes
        x = rng.normal(size=(20, 16, d))[:, ::2] * 10.0 ** rng.uniform(-4, 2, size=(20, 8, 1))
        np.testing.assert_array_equal(row_norm(x), np.linalg.norm(x, axis=-1))
    assert row_norm(np.array([3.0, 4.0])) == 5.0


def test_far_stick_and_shelf_terms_vanish() -> None:
    """Computed for every sample (no batch-wide skip): far from the arm the stick's and the
    shelf's terms are below 1e-9 of their weights, and one sample by the plate does not
    change another's."""
    w = costs.CostWeights()
    boxes = (costs.Box((0.0, -0.4, 1.2), (0.1, 0.1, 0.01)),)
    far = traj(state(ee=(0.5, 0.3, 1.2)))
    assert costs.obstacle_cost(far, w, boxes)[0, 0] < 1e-9 * w.obstacle
    near = traj(state(ee=(0.5, 0.3, 1.2)), state(ee=(0.0, -0.4, 1.23)))
    c = costs.obstacle_cost(near, w, boxes)
    assert c[1, 0] > 0.1 * w.obstacle and c[0, 0] < 1e-9 * w.obstacle
    stick = {costs.ENV_STICK_POS: np.array([0.5, 0.3, 1.45]), costs.ENV_STICK_VEL: np.zeros(3)}
    off = {costs.ENV_STICK_POS: np.array([0.5, 3.0, 1.45]), costs.ENV_STICK_VEL: np.zeros(3)}
    ws = costs.CostWeights(table=0.0, limits=0.0, joint_speed=0.0)
    assert costs.collision_cost(far, EnvState(values=off), ws)[0, 0] < 1e-9 * ws.stick
    assert costs.collision_cost(far, EnvState(values=stick), ws)[0, 0] > 0.0


def test_orientation_metric() -> None:
    assert geometry.symmetric_orientation_error(np.array(IDENT), np.array(IDENT)) == pytest.approx(
        0
    )
    # a quarter turn maps the cube's axes onto each other: no error for a symmetric cube
    q90 = np.array(yaw(math.pi / 2))
    assert geometry.symmetric_orientation_error(np.array(IDENT), q90) == pytest.approx(0, abs=1e-12)
    e = geometry.symmetric_orientation_error(np.array(IDENT), np.array(yaw(0.3)))
    assert e == pytest.approx(2 - 2 * math.cos(0.3))
    batch = geometry.symmetric_orientation_error(np.tile(IDENT, (4, 3, 1)), np.array(yaw(0.3)))
    assert batch.shape == (4, 3)


def test_reach_prefers_the_cube_and_the_requested_tilt() -> None:
    w = costs.CostWeights()
    near = state(ee=(0.0, 0.0, 1.025 + w.reach_offset))
    far = state(ee=(0.1, 0.0, 1.2))
    side = state(ee=(0.0, 0.0, 1.025 + w.reach_offset), ee_z=(1.0, 0.0, 0.0))
    top = no_collision("reach", grasp="top")(traj(near, far, side), EnvState())
    assert top.shape == (3, 2)
    assert top[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert top[1, 0] == pytest.approx(w.reach * math.hypot(0.1, 1.2 - 1.025 - w.reach_offset))
    assert top[2, 0] == pytest.approx(w.tilt)
    # the side grasp's gripper axis 60 degrees from the vertical (|cos| = side_psi 0.5)
    tilted_z = (math.sin(math.acos(w.side_psi)), 0.0, -w.side_psi)
    tilted = state(ee=(0.0, 0.0, 1.025 + w.reach_offset), ee_z=tilted_z)
    side_cost = no_collision("reach", grasp="side")(traj(near, tilted, side), EnvState())
    assert side_cost[1, 0] == pytest.approx(0.0, abs=1e-9)
    assert side_cost[0, 0] == pytest.approx((1 - w.side_psi) * w.tilt)
    assert side_cost[2, 0] == pytest.approx(w.side_psi * w.tilt)
    flat = no_collision("reach", psi=0.0)(traj(near, side), EnvState())  # the paper's psi = 0
    assert flat[0, 0] == pytest.approx(w.tilt) and flat[1, 0] == pytest.approx(0.0, abs=1e-9)


def test_top_reach_gate_holds_the_hand_up_off_the_cube() -> None:
    w = costs.CostWeights()
    top = no_collision("reach", grasp="top")
    z_target = 1.025 + w.reach_offset
    low = 0.03  # 3 cm under the hover height
    z = z_target + w.reach_hover_height - low

    def gate(dx: float) -> float:
        """The reach cost less its distance term, for the hand dx off the cube (x)."""
        c = top(traj(state(ee=(dx, 0.0, z))), EnvState())[0, 0]
        return float(c - w.reach * math.hypot(dx, z - z_target))

    assert gate(0.0) == pytest.approx(0.0, abs=1e-9)
    # within reach_near: the hover gate alone, linear in the offset
    assert gate(0.5 * w.reach_near) == pytest.approx(0.5 * w.reach_hover * low)
    assert gate(w.reach_near) == pytest.approx(w.reach_hover * low)
    # beyond it the far gate adds its weight over one more reach_near, then stays
    assert gate(1.5 * w.reach_near) == pytest.approx(
        (w.reach_hover + 0.5 * w.reach_hover_far) * low
    )
    full = (w.reach_hover + w.reach_hover_far) * low
    assert gate(2 * w.reach_near) == pytest.approx(full)
    assert gate(4 * w.reach_near) == pytest.approx(full)
    # the far gate outweighs the reach term's pull down at a 3.6 cm offset: going up the
    # 3 cm to the hover height lowers the cost; with the hover gate alone it raised it
    pair = traj(state(ee=(0.036, 0.0, z)), state(ee=(0.036, 0.0, z + low)))
    up = top(pair, EnvState())
    assert up[1, 0] < up[0, 0]
    spec = CostSpec("reach", {"grasp": "top", "collision": False})
    alone = costs.build_cost(spec, costs.CostWeights(reach_hover_far=0.0))(pair, EnvState())
    assert alone[1, 0] > alone[0, 0]


def test_pick_place_and_preplace() -> None:
    w = costs.CostWeights()
    at = (0.0, 0.0, 1.025 + w.reach_offset)
    pick = no_collision("pick")(traj(state(ee=at, gap=0.08), state(ee=at, gap=0.05)), EnvState())
    assert pick[0, 0] == pytest.approx(w.gripper)
    assert pick[1, 0] == pytest.approx(w.gripper * 0.05 / 0.08)
    place = no_collision("place")
    on_b = (0.0, 0.2, 1.025 + 0.05)
    c = place(traj(state(a=on_b, gap=0.08), state(a=on_b, gap=0.05)), EnvState())
    assert c[0, 0] == pytest.approx(0.0, abs=1e-9) and c[1, 0] > c[0, 0]
    pre = no_collision("prePlace")
    above = (0.0, 0.2, 1.025 + w.preplace_height)
    c = pre(
        traj(
            state(a=above, gap=0.0),
            state(a=above, gap=0.0, a_quat=yaw(0.3)),
            state(a=(0.0, 0.0, 1.025), gap=0.0),
        ),
        EnvState(),
    )
    assert c[0, 0] == pytest.approx(0.0, abs=1e-9)
    # turned 0.3 rad on the pre-place point: the orientation term, and (phi 0.089 above
    # preplace_ori_near) the lift term holds it at the hover height until it is turned
    phi = 2 - 2 * math.cos(0.3)
    assert c[1, 0] == pytest.approx(w.preplace_ori * phi + w.preplace_lift * w.preplace_hover)
    free = costs.build_cost(
        CostSpec("prePlace", {"collision": False}), costs.CostWeights(preplace_ori_near=0.0)
    )
    turned = traj(state(a=above, gap=0.0, a_quat=yaw(0.3)))
    assert free(turned, EnvState())[0, 0] == pytest.approx(w.preplace_ori * phi)
    # 0.2 m from the pre-place point: the lift term asks for the hover height too
    lift = w.preplace_lift * (w.preplace_height + w.preplace_hover)
    assert c[2, 0] == pytest.approx(w.preplace_dist * math.hypot(0.2, w.preplace_height) + lift)


def test_collision_cost_guards_the_arm_hand_and_fingertips() -> None:
    w = costs.CostWeights(table=0.0)
    ee = (0.0, 0.0, 1.3)
    cost = costs.build_cost(CostSpec("pick"), w)
    base = no_collision("pick")
    t = traj(state(ee=ee))
    assert np.allclose(cost(t, EnvState()), base(t, EnvState()))  # no stick known
    hit = EnvState(values={"stick_pos": np.array([0.0, 0.0, 1.3]), "stick_vel": np.zeros(3)})
    away = EnvState(values={"stick_pos": np.array([0.0, 0.5, 1.3]), "stick_vel": np.zeros(3)})
    extra_hit = (cost(t, hit) - base(t, EnvState()))[0]

    def term(gap: float, radius: float) -> float:
        return math.exp(-max(gap - radius - w.stick_radius, 0.0) / w.stick_scale)

    # the stick's axis through the grasp point: the flange -> grasp point segment
    # touches it, the hand's crosswise capsule is hand_back above it (hand pointing
    # down), the fingertips 0.04 m beside it, elbow and wrist segments 0.6 m above
    expected = (
        2 * term(0.6, w.arm_radius)
        + term(0.0, w.arm_radius)
        + term(w.hand_back, w.hand_radius)
        + 2 * term(0.04, 0.0)
    )
    assert extra_hit[0] == pytest.approx(w.stick * expected, rel=1e-6)
    assert (cost(t, away) - base(t, EnvState()))[0, 0] < 0.01
    # 1 m away every capsule clears it by more than 18 stick_scale: below 1e-6 of stick
    far = EnvState(values={"stick_pos": np.array([0.0, 1.0, 1.3]), "stick_vel": np.zeros(3)})
    np.testing.assert_allclose(cost(t, far), base(t, EnvState()), rtol=0, atol=1e-6 * w.stick)
    # the forearm alone crossing the stick's axis counts too
    forearm = state(ee=(0.0, -0.3, 1.1), arm=((0.0, 0.6, 0.2), (0.0, 0.3, 0.2), (0.0, 0.3, 0.2)))
    cross = (cost(traj(forearm), hit) - base(traj(forearm), EnvState()))[0, 0]
    assert cross >= w.stick


def test_stick_shadow_weights_what_lies_ahead_of_the_stick() -> None:
    a = np.array([[-0.25, 0.0, 1.3]])
    b = np.array([[0.25, 0.0, 1.3]])
    # a vertical segment through the stick's height, 0.3 m further along +y
    seg0 = np.array([0.0, 0.3, 1.2]).reshape(1, 1, 1, 3)
    seg1 = np.array([0.0, 0.3, 1.4]).reshape(1, 1, 1, 3)
    towards = np.array([0.0, 0.1, 0.0])
    gap, weight = costs.stick_gap(seg0, seg1, a, b, towards, shadow=3.0)
    # ahead of the stick: the gap across its path (0), weighted by the time to arrival
    assert gap[0, 0, 0] == pytest.approx(0.0, abs=1e-12)
    assert weight[0, 0, 0] == pytest.approx(math.exp(-0.3 / (0.1 * 3.0)))
    gap, weight = costs.stick_gap(seg0, seg1, a, b, -towards, shadow=3.0)
    assert gap[0, 0, 0] == pytest.approx(0.3) and weight[0, 0, 0] == 1.0  # moving away
    gap, weight = costs.stick_gap(seg0, seg1, a, b, towards, shadow=0.0)
    assert gap[0, 0, 0] == pytest.approx(0.3) and weight[0, 0, 0] == 1.0  # no shadow
    # running ahead lowers the term only by exp(-d / (v shadow)); clearing the path
    # (the whole arm 0.3 m over the stick) removes it
    w = costs.CostWeights(table=0.0)
    cost = costs.build_cost(CostSpec("reach"), w)
    coming = EnvState(values={"stick_pos": np.array([0.0, 0.0, 1.3]), "stick_vel": towards})
    up = ((-0.3, 0.0, 0.1), (-0.1, 0.0, 0.1), (0.0, 0.0, 0.1))
    low, ahead, over = (
        state(ee=e, arm=up) for e in ((0.0, 0.3, 1.25), (0.0, 0.35, 1.25), (0.0, 0.3, 1.6))
    )
    t = traj(low, ahead, over)
    c = (cost(t, coming) - no_collision("reach")(t, EnvState()))[:, 0]
    assert c[1] / c[0] == pytest.approx(math.exp(-0.05 / (0.1 * w.stick_shadow)), rel=1e-6)
    assert c[2] < 0.01 * c[0]


def test_segment_segment_distance() -> None:
    rng = np.random.default_rng(0)
    p0, p1, q0, q1 = (rng.normal(size=(200, 3)) for _ in range(4))
    d = geometry.segment_segment_distance(p0, p1, q0, q1)
    s = np.linspace(0.0, 1.0, 301)
    for i in range(0, 200, 10):
        on_p = p0[i] + s[:, None] * (p1[i] - p0[i])
        on_q = q0[i] + s[:, None] * (q1[i] - q0[i])
        grid = np.linalg.norm(on_p[:, None] - on_q[None], axis=-1).min()
        assert d[i] <= grid + 1e-12 and d[i] > grid - 1e-3
    x, y, z = np.eye(3)
    dist = geometry.segment_segment_distance
    assert dist(0 * x, x, y, x + y) == pytest.approx(1.0)  # parallel
    assert dist(-x, x, 0.5 * z - y, 0.5 * z + y) == pytest.approx(0.5)  # crossing
    assert dist(0 * x, 0 * x, 2 * x, 3 * x) == pytest.approx(2.0)  # a point and a segment


def test_joint_limit_margin() -> None:
    w = costs.CostWeights()
    q = np.broadcast_to(np.asarray(HOME_Q), (3, 1, 7)).copy()
    q[1, 0, 3] = JOINT_LIMITS[3][0] + 0.1  # elbow 0.1 rad from its limit
    q[2, 0, 5] = JOINT_LIMITS[5][1]  # wrist on its limit
    m = costs.joint_limit_margin(q, w)[:, 0]
    assert m[0] == 0.0
    assert m[1] == pytest.approx((w.limit_margin - 0.1) / w.limit_margin)
    assert m[2] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="arm needs 7"):
        costs.joint_limit_margin(np.zeros((1, 1, 3)), w)


def test_joint_speed_cost() -> None:
    w = costs.CostWeights()
    v = np.zeros((2, 1, 9))
    v[1, 0, 2] = 1.0  # joint 3 at 1 rad/s
    v[1, 0, 8] = 5.0  # a finger: not an arm joint
    assert costs.joint_speed_squared(v, w)[:, 0] == pytest.approx([0.0, 1.0])
    t = traj(state(), state())
    t.qvel[1, :, 2] = 1.0
    c = costs.collision_cost(t, EnvState(), costs.CostWeights(stick=0.0, table=0.0))
    assert c[:, 0] == pytest.approx([0.0, w.joint_speed])
    with pytest.raises(ValueError, match="arm needs 7"):
        costs.joint_speed_squared(np.zeros((1, 1, 3)), w)


def test_table_term_grows_near_the_table() -> None:
    w = costs.CostWeights(stick=0.0)
    c = costs.collision_cost(traj(state(ee=(0, 0, 1.2)), state(ee=(0, 0, 1.001))), EnvState(), w)
    assert c[0, 0] < 1e-6 < c[1, 0]


def test_build_cost_registry_fails_loudly() -> None:
    with pytest.raises(KeyError, match="reach, pick, prePlace, place"):
        costs.build_cost(CostSpec("push"))
    with pytest.raises(ValueError, match="grasp"):
        costs.build_cost(CostSpec("reach", {"speed": 1}))
    with pytest.raises(ValueError, match="top, side"):
        costs.build_cost(CostSpec("reach", {"grasp": "diagonal"}))
    for name in costs.ACTIONS:
        out = costs.build_cost(CostSpec(name))(traj(state(), state(gap=0.0)), EnvState())
        assert out.shape == (2, 2) and np.isfinite(out).all()


def test_weights_follow_the_scene() -> None:
    cfg = scene.SceneConfig(cube_edge=0.06, table_top=0.8)
    w = costs.CostWeights.for_scene(cfg, reach=5.0)
    assert (w.cube_edge, w.table_top, w.reach) == (0.06, 0.8, 5.0)


def test_observers() -> None:
    cfg = observer.ObserverConfig()
    far = state(ee=(0.0, 0.0, 1.2))
    assert observer.observe(far, cfg) == {"reach": 1, "hold": 1, "preplace": 1, "placed": 1}
    grasped = state(ee=(0.0, 0.0, 1.03), gap=0.049)
    obs = observer.observe(grasped, cfg)
    assert obs["reach"] == 0 and obs["hold"] == 0
    assert observer.observe(state(gap=0.0))["hold"] == 1  # closed on nothing
    # the gap of a held cube with the cube elsewhere: empty fingers passing the band
    empty = state(ee=(0.0, 0.0, 1.2), gap=0.049)
    assert observer.observe(empty, cfg)["hold"] == 1
    gap_only = observer.ObserverConfig(hold_cube_distance=None)
    assert observer.observe(empty, gap_only)["hold"] == 0
    above = (0.0, 0.2, 1.025 + cfg.preplace_height)
    assert observer.observe(state(a=above, gap=0.049))["preplace"] == 0
    assert observer.observe(state(a=above, gap=0.049, a_quat=yaw(0.3)))["preplace"] == 1
    assert observer.observe(state(a=above, gap=0.049, a_quat=yaw(math.pi / 2)))["preplace"] == 0
    on_b = (0.002, 0.2, 1.025 + 0.05)
    assert observer.observe(state(a=on_b, gap=0.049))["placed"] == 1  # still in the hand
    assert observer.observe(state(a=on_b, gap=0.08))["placed"] == 0
    loose = observer.ObserverConfig(placed_requires_release=False)
    assert observer.observe(state(a=on_b, gap=0.049), loose)["placed"] == 0
    assert observer.observe(state(a=(0.0, 0.2, 1.14), gap=0.08))["placed"] == 1
    # resting on B: "preplace" only on the place itself, not 12 mm off it
    assert observer.observe(state(a=on_b, gap=0.08))["preplace"] == 0
    off = (0.012, 0.2, 1.025 + 0.05)
    assert observer.observe(state(a=off, gap=0.08)) == {
        "reach": 1, "hold": 1, "preplace": 1, "placed": 1
    }  # fmt: skip
    lifted = (0.012, 0.2, 1.025 + 0.053)  # the same offset, carried 3 mm above B
    assert observer.observe(state(a=lifted, gap=0.049))["preplace"] == 0
    no_rest = observer.ObserverConfig(rest_margin=0.0)
    assert observer.observe(state(a=off, gap=0.08), no_rest)["preplace"] == 0
    row = np.zeros(_adr)
    for n, v in grasped.items():
        row[LAYOUT.slices[n]] = v
    assert observer.observe_sensordata(row, LAYOUT) == obs
