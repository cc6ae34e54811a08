"""Rollout backend against a plain mj_step loop; world model sanity."""

import mujoco
import numpy as np
from m3p2i_aip.core.m3p2i.rollout import RolloutBackend, get_state
from m3p2i_aip.scenarios.push_pull.cases import Start
from m3p2i_aip.scenarios.push_pull.config import ArenaConfig
from m3p2i_aip.scenarios.push_pull.model import build_spec
from m3p2i_aip.scenarios.push_pull.world import PushPullWorld


def test_rollout_matches_mj_step():
    m = build_spec(ArenaConfig(), "rollout").compile()
    d = mujoco.MjData(m)
    d.qpos[:] = [0.0, 0.0, 0.0, 0.5, 0.1]
    mujoco.mj_forward(m, d)
    s0 = get_state(m, d)
    rng = np.random.default_rng(0)
    controls = rng.uniform(-3, 3, (6, 15, 3))
    controls[..., 2] = rng.uniform(0, 1, (6, 15))
    with RolloutBackend(m, 15, 0.05, 8, nthread=2) as b:
        out = b.run(s0, controls)
    for k in range(6):
        dd = mujoco.MjData(m)
        mujoco.mj_setState(m, dd, s0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        for t in range(15):
            dd.ctrl[:] = controls[k, t]
            mujoco.mj_step(m, dd)
            np.testing.assert_allclose(out.qpos[k, t], dd.qpos, atol=1e-10)
            np.testing.assert_allclose(out.qvel[k, t], dd.qvel, atol=1e-10)
    assert not out.diverged.any()


def test_substeps_match_a_finer_model():
    cfg = ArenaConfig(rollout_timestep=0.025)
    m = build_spec(cfg, "rollout").compile()
    d = mujoco.MjData(m)
    s0 = get_state(m, d)
    controls = np.full((2, 4, 3), 0.5)
    with RolloutBackend(m, 4, 0.05, 2, nthread=1) as b:
        assert b.substeps == 2
        out = b.run(s0, controls)
    for t in range(8):
        d.ctrl[:] = 0.5
        mujoco.mj_step(m, d)
        if t % 2 == 1:
            np.testing.assert_allclose(out.qpos[0, t // 2], d.qpos, atol=1e-10)


def test_pushing_hard_never_leaves_the_arena():
    w = PushPullWorld(ArenaConfig(), Start(robot=(3.0, 0.0), box=(3.5, 0.0), dyn_speed=0.0))
    for _ in range(100):
        w.step(np.array([3.0, 0.3, 0.0]), 0.04)
        assert w.inside_arena()
    assert abs(w.box_pos()[2] - 0.05) < 0.02  # stays on the floor


def test_suction_pulls_and_does_not_push():
    w = PushPullWorld(ArenaConfig(), Start(robot=(0.0, 0.0), box=(0.0, 0.45), dyn_speed=0.0))
    w.step(np.array([0.0, 0.0, 0.0]), 0.5)
    np.testing.assert_allclose(
        w.box_pos()[:2], [0.0, 0.45], atol=1e-3
    )  # no repulsion at a distance
    for _ in range(25):
        w.step(np.array([0.0, -1.0, 1.0]), 0.04)
    assert w.box_pos()[1] < -0.4  # followed the robot
    assert np.linalg.norm(w.box_pos()[:2] - w.robot_pos()) < 0.56


def test_obstacle_bounces_and_contacts_are_counted():
    w = PushPullWorld(
        ArenaConfig(),
        Start(
            robot=(0.0, -1.0),
            box=(2.5, -2.5),
            dyn_pos=(0.0, 0.0),
            dyn_heading=-np.pi / 2,
            dyn_speed=1.0,
        ),
    )
    for _ in range(25):
        w.step(np.zeros(3), 0.04)
    assert w.obstacle_contacts.touched
    w2 = PushPullWorld(ArenaConfig(), Start(dyn_pos=(3.5, 0.0), dyn_heading=0.0, dyn_speed=1.0))
    w2.step(np.zeros(3), 1.0)
    assert w2.dyn_vel[0] < 0 and abs(w2.dyn_pos()[0]) <= 3.75 + 1e-9


def test_rollout_model_collides_through_its_pairs_only():
    # explicit pairs, no broad phase: every geom has contype = conaffinity = 0
    m = build_spec(ArenaConfig(), "rollout").compile()
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    names = {
        frozenset((m.geom(int(a)).name, m.geom(int(b)).name))
        for a, b in zip(m.pair_geom1, m.pair_geom2, strict=True)
    }
    assert len(names) == m.npair == 23
    assert {frozenset(("robot", "box")), frozenset(("box_corner0", "wall_px"))} <= names
    # the robot 1 cm into the box's face: a contact along x through the pair
    d = mujoco.MjData(m)
    d.qpos[:] = [0.0, 0.0, 0.39, 0.0, 0.0]
    mujoco.mj_forward(m, d)
    assert d.ncon >= 1
    for c in d.contact[: d.ncon]:
        assert abs(c.dist + 0.01) < 1e-6
        np.testing.assert_allclose(np.abs(c.frame[:3]), [1.0, 0.0, 0.0], atol=1e-6)


def test_chunking_does_not_change_the_rollouts():
    m = build_spec(ArenaConfig(), "rollout").compile()
    d = mujoco.MjData(m)
    d.qpos[:] = [3.35, 0.0, 3.75, 0.0, 0.0]
    mujoco.mj_forward(m, d)
    s0 = get_state(m, d)
    controls = np.random.default_rng(1).uniform(-3, 3, (40, 15, 3))
    controls[..., 2] = 0.0
    outs = []
    for chunks in (1, 2, 10):
        with RolloutBackend(m, 15, 0.05, 40, nthread=2, chunks_per_thread=chunks) as b:
            outs.append(b.run(s0, controls).qpos.copy())
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_array_equal(outs[0], outs[2])


def test_fidelity_of_the_rollout_model_in_the_open_and_pushing():
    from m3p2i_aip.scenarios.push_pull.fidelity import STATES, compare

    spec = build_spec(ArenaConfig(), "rollout")
    rows = compare({"rollout": spec}, {k: STATES[k] for k in ("free", "push")}, warmup=2, stride=10)
    by = {r.state: r for r in rows}
    assert by["free"].box_error_mean < 0.01 and by["free"].cost_rank_corr > 0.95
    assert by["push"].cost_rank_corr > 0.8 and by["push"].box_error_mean < 0.6


def test_obstacle_driving_into_a_wedged_box_turns_back_instead_of_flinging_it():
    # the kinematic obstacle drives into the corner where the robot holds the box
    # against the walls (corner-corner seed 0): it used to squeeze the box out at 7 m/s
    w = PushPullWorld(
        ArenaConfig(),
        Start(robot=(3.74, 3.66), box=(3.73, 3.27), box_yaw=-1.6, dyn_pos=(3.33, 3.65),
              dyn_heading=-0.65, dyn_speed=0.2),
    )  # fmt: skip
    v0 = w.dyn_vel.copy()
    top_speed, last = 0.0, w.box_pos()
    for _ in range(75):
        w.step(np.array([0.5, 0.5, 1.0]), 0.04)
        p = w.box_pos()
        top_speed = max(top_speed, float(np.linalg.norm(p[:2] - last[:2])) / 0.04)
        last = p
        assert p[2] < 0.06  # stays flat on the floor
    assert top_speed < 1.0
    assert float(w.dyn_vel @ v0) < 0  # it turned back
    assert abs(float(np.linalg.norm(w.dyn_vel)) - 0.2) < 1e-9  # at its own speed


def test_obstacle_still_pushes_a_free_box():
    w = PushPullWorld(
        ArenaConfig(),
        Start(robot=(-3.0, -3.0), box=(0.5, 0.0), dyn_pos=(0.0, 0.0), dyn_heading=0.0,
              dyn_speed=0.2),
    )  # fmt: skip
    w.step(np.zeros(3), 2.0)
    assert w.dyn_vel[0] > 0  # kept going
    assert w.box_pos()[0] > 0.55  # and pushed the box along


def test_backend_for_controller_takes_horizon_step_and_batch_from_the_config():
    from m3p2i_aip.scenarios.push_pull.scenario import PushPullConfig

    cc = PushPullConfig().controller
    m = build_spec(ArenaConfig(), "rollout").compile()
    with RolloutBackend.for_controller(m, cc, alternatives=3, nthread=1) as b:
        assert (b.horizon, b.dt, b.max_batch) == (cc.horizon, cc.dt, 3 * cc.samples_per_alternative)
