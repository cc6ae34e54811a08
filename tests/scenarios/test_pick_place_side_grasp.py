"""Side grasp under the shelf: box distances, IK, the planner, approach and clearance costs,
the shelf's geometry (a top grasp blocked, the planned side grasp clear) and one episode."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from m3p2i_aip.core.types import EnvState, Trajectory
from m3p2i_aip.scenarios.pick_place import costs, geometry, obstacles, scene
from m3p2i_aip.scenarios.pick_place.arm import HOME_Q, JOINT_LIMITS
from m3p2i_aip.scenarios.pick_place.ik import ArmIK
from m3p2i_aip.scenarios.pick_place.scenario import PickPlaceScenario
from m3p2i_aip.scenarios.pick_place.side_grasp import SideGrasp

from tests.support import episode

IDENT = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def scenario(pick_place: PickPlaceScenario) -> PickPlaceScenario:
    return pick_place


def shelf_cube(cfg: scene.SceneConfig) -> np.ndarray:
    return np.array([cfg.shelf_xy[0], cfg.shelf_xy[1], cfg.shelf_cube_z])


def test_point_box_distance() -> None:
    c, h = np.zeros(3), np.array([0.1, 0.2, 0.3])
    p = np.array([[0.3, 0.0, 0.0], [0.2, 0.3, 0.0], [0.05, 0.0, 0.0], [0.0, 0.0, 0.0]])
    d = geometry.point_box_distance(p, c, h)
    assert d == pytest.approx([0.2, math.hypot(0.1, 0.1), -0.05, -0.1])


def test_ik_reaches_a_pose_from_forward_kinematics(scenario: PickPlaceScenario) -> None:
    ik = ArmIK(scenario.rollout_model, JOINT_LIMITS)
    q_true = np.array(HOME_Q) + np.array([0.3, 0.4, -0.2, 0.3, -0.8, 0.4, 0.2])
    pos, rot = ik.forward(q_true)
    for sign in (1.0, -1.0):  # the fingers are symmetric: either closing direction
        seed = np.array(HOME_Q)
        if sign < 0:
            seed[6] -= math.pi  # the hand turned over: seeded so, joint 7 stays in its range
        r = ik.solve(pos, rot[:, 2], sign * rot[:, 1], seed)
        assert r.ok(), r
        p, rr = ik.forward(r.q)
        assert np.linalg.norm(p - pos) < 0.003
        assert rr[:, 2] @ rot[:, 2] > 0.995 and sign * (rr[:, 1] @ rot[:, 1]) > 0.995
        lo, hi = np.array(JOINT_LIMITS).T
        assert np.all(r.q > lo) and np.all(r.q < hi)


def test_planner_picks_a_clear_tilted_grasp_for_the_shelf_cube(
    scenario: PickPlaceScenario,
) -> None:
    cfg = scenario.cfg.scene
    planner = scenario.side_planner
    a = shelf_cube(cfg)
    b = np.array([cfg.cube_b_xy[0], cfg.cube_b_xy[1], cfg.table_cube_z])
    g = planner.plan(a, IDENT, b, IDENT)
    assert isinstance(g, SideGrasp)
    assert abs(g.approach[2]) == pytest.approx(scenario.weights.side_psi, abs=1e-9)
    assert abs(g.approach @ g.closing) < 1e-9 and abs(g.closing[2]) < 1e-9
    pos, rot = planner.ik.forward(g.q_grasp)
    assert np.linalg.norm(pos - g.target) < 0.003 and rot[:, 2] @ g.approach > 0.99
    pos_pre, _ = planner.ik.forward(g.q_pre)
    assert np.linalg.norm(pos_pre - (g.target - g.standoff * g.approach)) < 0.003
    assert planner.plan(a + 0.001, IDENT, b, IDENT) is g  # cached within the key's rounding
    # out of the arm's reach: no side grasp
    assert planner.plan(np.array([1.5, 1.5, 1.025]), IDENT, b, IDENT) is None


def test_shelf_blocks_a_top_grasp_but_not_the_planned_side_grasp(
    scenario: PickPlaceScenario,
) -> None:
    cfg = scenario.cfg.scene
    world = scene.build_world_model(cfg)
    data = mujoco.MjData(world)
    a = shelf_cube(cfg)
    b = np.array([cfg.cube_b_xy[0], cfg.cube_b_xy[1], cfg.table_cube_z])
    shelf = {world.geom(n).id for n in scene.SHELF_OBSTACLE_GEOMS}

    def shelf_contacts(q: np.ndarray) -> int:
        mujoco.mj_resetData(world, data)
        data.qpos[:7] = q
        mujoco.mj_forward(world, data)
        return sum(
            1
            for c in data.contact[: data.ncon]
            if c.dist < 0 and (int(c.geom1) in shelf or int(c.geom2) in shelf)
        )

    ik = scenario.side_planner.ik
    down = np.array([0.0, 0.0, -1.0])
    top = ik.solve(a + [0, 0, scenario.weights.reach_offset], down, [0, 1.0, 0], np.array(HOME_Q))
    assert top.ok()
    assert shelf_contacts(top.q) > 0  # a vertical hand's wrist is in the plate
    g = scenario.side_planner.plan(a, IDENT, b, IDENT)
    assert g is not None
    assert shelf_contacts(g.q_grasp) == 0 and shelf_contacts(g.q_pre) == 0


def _traj(scenario: PickPlaceScenario, qs: np.ndarray, a: np.ndarray) -> Trajectory:
    """Rollout-model sensors for joint configurations qs (K, 7), cube A at a, T = 1."""
    m = scenario.rollout_model
    d = mujoco.MjData(m)
    adr = int(m.joint(f"{scene.CUBE_A}_joint").qposadr[0])
    sens, qpos = [], []
    for q in qs:
        mujoco.mj_resetData(m, d)
        d.qpos[:7] = q
        d.qpos[adr : adr + 3] = a
        mujoco.mj_forward(m, d)
        sens.append(d.sensordata.copy())
        qpos.append(d.qpos.copy())
    S = np.array(sens)[:, None, :]
    Q = np.array(qpos)[:, None, :]
    return Trajectory(
        Q, np.zeros((len(qs), 1, m.nv)), np.zeros((len(qs), 1, m.nu)), S, scenario.layout, 0.02
    )


def test_side_approach_runs_through_the_pre_grasp_point(scenario: PickPlaceScenario) -> None:
    w = scenario.weights
    cfg = scenario.cfg.scene
    a = shelf_cube(cfg)
    g = scenario.side_planner.plan(a, IDENT, a + [0, 0.5, -0.1], IDENT)
    assert g is not None
    back = -g.approach
    tr = _traj(scenario, np.array([g.q_grasp, g.q_pre]), a)
    offsets = np.array(
        [
            [0.5 * g.standoff * back],  # on the line, half way in
            [0.06 * np.array([0.0, 0.0, 1.0])],  # 6 cm above the target: off the line
            [g.standoff * back],  # at the pre-grasp point
        ]
    )
    many = Trajectory(
        np.repeat(tr.qpos[:1], 3, 0),
        tr.qvel[:1].repeat(3, 0),
        tr.ctrl[:1].repeat(3, 0),
        tr.sensor[:1].repeat(3, 0),
        tr.layout,
        tr.dt,
    )
    funnel, guide = costs.side_approach(many, offsets, g, w)
    assert funnel[0, 0] == pytest.approx(0.5 * g.standoff)
    above = np.linalg.norm(offsets[1, 0] - g.standoff * back) + g.standoff
    assert funnel[1, 0] == pytest.approx(above) and above > 0.06 + 0.1
    assert funnel[2, 0] == pytest.approx(g.standoff)
    assert guide[0, 0] == pytest.approx(0.0, abs=1e-9)  # on the line: no guide
    assert guide[1, 0] > 0.0  # off the line, away from q_ref (q_grasp here)


def test_top_clearance_and_obstacle_costs(scenario: PickPlaceScenario) -> None:
    w = scenario.weights
    cfg = scenario.cfg.scene
    box = obstacles.shelf_obstacles(cfg)
    planner = scenario.side_planner
    under = _traj(scenario, np.array([HOME_Q]), shelf_cube(cfg))
    on_table = _traj(scenario, np.array([HOME_Q]), np.array([0.0, 0.2, cfg.table_cube_z]))
    near_shelf = np.array([0.0, -0.2, cfg.table_cube_z])  # the disturbances' nearest
    assert planner.top_clearance(shelf_cube(cfg), IDENT) < 0  # link 7 in the plate
    assert planner.top_clearance(near_shelf, IDENT) > 0.04
    env = EnvState()
    assert costs.top_clearance_cost(under, env, w, planner)[0, 0] == pytest.approx(w.top_clearance)
    assert costs.top_clearance_cost(on_table, env, w, planner)[0, 0] < 1e-3 * w.top_clearance
    # the start state's cube pose in the env wins over the rollouts' first step
    moved = EnvState(values={n: on_table.s(n)[0, 0] for n in costs.CUBE_POSE_SENSORS})
    assert costs.top_clearance_cost(under, moved, w, planner)[0, 0] < 1e-3 * w.top_clearance
    # at home the arm is far from the shelf; a vertical hand under the plate has its
    # flange point in it, about 1 per point inside
    home = _traj(scenario, np.array([HOME_Q]), shelf_cube(cfg))
    assert costs.obstacle_cost(home, w, box)[0, 0] < 1e-3 * w.obstacle
    top = planner.ik.solve(
        shelf_cube(cfg) + [0, 0, w.reach_offset],
        np.array([0, 0, -1.0]),
        np.array([0, 1.0, 0]),
        np.array(HOME_Q),
    )
    assert top.ok()
    under_plate = _traj(scenario, np.array([top.q]), shelf_cube(cfg))
    assert costs.obstacle_cost(under_plate, w, box)[0, 0] > 0.9 * w.obstacle
    centre = np.array([box[0].centre])
    pts = obstacles.clearance_points(
        centre, centre, centre, centre, np.eye(3)[None], w.hand_back, w.hand_half_width
    )
    c = obstacles.clearance(pts, np.asarray(obstacles.POINT_RADII), box)
    assert np.all(c[0, :5] < 0)  # elbow .. grasp point inside the plate
    assert c[0, 5] > 0  # the hand's centre hangs hand_back below it


def test_seeded_shelf_episode_grasps_from_the_side(scenario: PickPlaceScenario) -> None:
    # seed 1: cube A on the stand under the plate; the top alternative's column is
    # blocked, the side alternative takes the weight, grasps tilted 60 degrees and
    # places it on B (6.0 s sim; the same episode over the stack, `up --case shelf`)
    r = episode(scenario, "shelf", 1, timeout=15.0)
    assert r.success, r
    assert r.value("grasp") == "side"
    tilt = r.value("grasp_tilt")
    assert tilt is not None and abs(tilt - scenario.weights.side_psi) < 0.1
    assert r.value("pos_error") < 0.02  # placed: within 0.01 when released
