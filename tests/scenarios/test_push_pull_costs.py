"""Every push-pull cost and the goal observer on hand-made states."""

import numpy as np
import pytest
from m3p2i_aip.core.types import CostSpec, EnvState, SensorLayout, Trajectory
from m3p2i_aip.scenarios.push_pull.config import ArenaConfig
from m3p2i_aip.scenarios.push_pull.costs import (
    CostWeights,
    build_skill,
    dyn_obstacle_cost,
    pull_cost,
    push_cost,
    room_behind,
)
from m3p2i_aip.scenarios.push_pull.geometry import phi_axes, phi_planar, quat_to_mat, yaw_mat
from m3p2i_aip.scenarios.push_pull.observer import GoalObserverConfig, goal_errors, observe_goal

GOAL = np.array([2.0, 0.0])


def traj(robot, box, yaw=0.0, ctrl=(0.0, 0.0, 0.0)):
    q = np.array([[[*robot, *box, yaw]]], dtype=float)
    return Trajectory(
        q,
        np.zeros_like(q),
        np.array([[ctrl]], dtype=float),
        np.zeros((1, 1, 0)),
        SensorLayout({}),
        0.05,
    )


W = CostWeights(ori=0.0, suction=0.0, room_pull=0.0)


def test_push_prefers_robot_behind_box():
    behind = push_cost(traj((-0.4, 0.0), (0.0, 0.0)), GOAL, W)
    front = push_cost(traj((0.4, 0.0), (0.0, 0.0)), GOAL, W)
    # both: 3 * 0.4 + 30 * 2; in front cos = 1 adds align_push (5) * 1
    assert behind[0, 0] == pytest.approx(3 * 0.4 + 30 * 2.0)
    assert front[0, 0] == pytest.approx(3 * 0.4 + 30 * 2.0 + 5.0)


def test_pull_prefers_robot_between_box_and_goal_and_moving_away():
    between = pull_cost(traj((0.4, 0.0), (0.0, 0.0), ctrl=(1.0, 0.0, 1.0)), GOAL, W)
    behind = pull_cost(traj((-0.4, 0.0), (0.0, 0.0), ctrl=(1.0, 0.0, 1.0)), GOAL, W)
    toward = pull_cost(traj((0.4, 0.0), (0.0, 0.0), ctrl=(-1.0, 0.0, 1.0)), GOAL, W)
    assert between[0, 0] == pytest.approx(3 * 0.4 + 30 * 2.0)
    assert behind[0, 0] == pytest.approx(
        3 * 0.4 + 30 * 2.0 + 7.0 + 1.8
    )  # align 7 h(1) + moving toward
    assert toward[0, 0] == pytest.approx(3 * 0.4 + 30 * 2.0 + 1.8)
    far = pull_cost(traj((1.0, 0.0), (0.0, 0.0), ctrl=(-1.0, 0.0, 1.0)), GOAL, W)
    assert far[0, 0] == pytest.approx(3 * 1.0 + 30 * 2.0)  # beyond the act_pull range


def test_suction_effort_and_orientation_terms():
    w = CostWeights(suction=15.0, ori=3.0)
    base = pull_cost(traj((0.4, 0.0), (0.0, 0.0), yaw=0.0, ctrl=(1, 0, 0)), GOAL, w)
    on = pull_cost(traj((0.4, 0.0), (0.0, 0.0), yaw=np.pi / 4, ctrl=(1, 0, 1)), GOAL, w)
    assert on[0, 0] - base[0, 0] == pytest.approx(15.0 + 3.0 * (2 - np.sqrt(2)))
    # half way out of reach (0.48 m between 0.4 and 0.56) half the effort; none beyond
    half = pull_cost(traj((0.48, 0.0), (0.0, 0.0), ctrl=(1, 0, 1)), GOAL, w)
    half0 = pull_cost(traj((0.48, 0.0), (0.0, 0.0), ctrl=(1, 0, 0)), GOAL, w)
    assert half[0, 0] - half0[0, 0] == pytest.approx(7.5)
    out = pull_cost(traj((0.7, 0.0), (0.0, 0.0), ctrl=(1, 0, 1)), GOAL, w)
    out0 = pull_cost(traj((0.7, 0.0), (0.0, 0.0), ctrl=(1, 0, 0)), GOAL, w)
    assert out[0, 0] == pytest.approx(out0[0, 0])


def test_room_behind_the_robot_to_the_walls():
    p = np.array([0.0, -3.0, -3.0, 4.0])
    q = np.array([0.0, -3.0, 0.0, 0.0])
    s = np.sqrt(0.5)
    ux, uy = np.array([1.0, -s, 0.0, -1.0]), np.array([0.0, -s, -1.0, 0.0])
    room = room_behind(p, q, ux, uy, 3.75)
    # along +x from the centre; along the diagonal into a corner; along -y; outside
    assert room == pytest.approx([3.75, 0.75 / s, 3.75, 0.0])


def test_pull_into_a_corner_costs_the_room_it_lacks():
    w = CostWeights(ori=0.0, suction=0.0, room_pull=20.0, room_pull_min=0.8)
    goal = np.array([-3.75, -3.75])
    s = np.sqrt(0.5)

    def diagonal(robot_at):  # the robot robot_at m from the corner, the box 0.4 m farther
        r = -3.75 + robot_at * s
        b = -3.75 + (robot_at + 0.4) * s
        return traj((r, r), (b, b), ctrl=(-1.0, -1.0, 1.0))

    open_ = pull_cost(diagonal(2.0), goal, w)[0, 0]
    near = pull_cost(diagonal(0.3), goal, w)[0, 0]
    # far from the walls the room costs nothing; 0.3 m from the corner it lacks 0.5 m
    assert open_ == pytest.approx(pull_cost(diagonal(2.0), goal, W)[0, 0])
    assert near - pull_cost(diagonal(0.3), goal, W)[0, 0] == pytest.approx(20.0 * 0.5)
    # pushing there pays no room (push needs none behind the robot)
    assert push_cost(diagonal(0.3), goal, w)[0, 0] == pytest.approx(
        push_cost(diagonal(0.3), goal, W)[0, 0]
    )
    skill = build_skill(CostSpec("pull", {"goal": [-3.75, -3.75]}), w, ArenaConfig())
    terms = skill.cost.terms(diagonal(0.3), EnvState(0.0, {}))
    assert terms["room_pull"][0, 0] == pytest.approx(10.0)


def test_phi_metric():
    assert phi_planar(np.pi / 2) == pytest.approx(0.0)
    assert phi_planar(np.pi / 4) == pytest.approx(2 - np.sqrt(2))
    q = np.array([np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)])  # 45 deg about z
    assert phi_axes(quat_to_mat(q), yaw_mat(0.0)) == pytest.approx(2 - np.sqrt(2))
    np.testing.assert_allclose(quat_to_mat(q), yaw_mat(np.pi / 4), atol=1e-12)


def test_dyn_obstacle_predicts_at_constant_velocity():
    t = traj((1.0, 0.0), (5.0, 5.0))
    env = EnvState(values={"dyn_pos": np.array([0.0, 0.0]), "dyn_vel": np.array([20.0, 0.0])})
    c = dyn_obstacle_cost(t, env, CostWeights(dyn_obs=2.0))
    assert c[0, 0] == pytest.approx(2.0)  # predicted at (1, 0) after one 0.05 s step
    assert dyn_obstacle_cost(t, EnvState(), CostWeights())[0, 0] == 0.0


def test_skills_bounds_and_unknown_names():
    push = build_skill(CostSpec("push", {"goal": [1, 2]}), CostWeights(), ArenaConfig())
    pull = build_skill(CostSpec("pull", {"goal": [1, 2]}), CostWeights(), ArenaConfig())
    assert push.u_max[2] == 0.0 and pull.u_min[2] == 1.0
    with pytest.raises(KeyError, match="known: push, pull"):
        build_skill(CostSpec("fly", {"goal": [0, 0]}), CostWeights(), ArenaConfig())
    with pytest.raises(KeyError, match="goal"):
        build_skill(CostSpec("push"), CostWeights(), ArenaConfig())


def test_goal_observer():
    cfg = GoalObserverConfig(delta=0.15)
    at = goal_errors(np.array([1.9, 0.05, 0.05]), np.array([1, 0, 0, 0.0]), GOAL)
    assert at.pos == pytest.approx(np.hypot(0.1, 0.05))
    assert observe_goal(at, cfg) == {"goal": 0}
    far = goal_errors(np.array([1.7, 0.0, 0.05]), np.array([1, 0, 0, 0.0]), GOAL)
    assert observe_goal(far, cfg) == {"goal": 1}
    q = np.array([np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)])
    assert observe_goal(goal_errors(np.array([2.0, 0.0, 0.05]), q, GOAL), cfg) == {"goal": 1}


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("kind", ["push", "pull"])
def test_the_compiled_skill_costs_equal_the_numpy_reference(kind: str, seed: int) -> None:
    """kernels.skill against push_cost / pull_cost + dyn_obstacle_cost on random states
    across the arena (and outside it, for the room term), strided as the rollouts are,
    with and without the moving obstacle: the same to 1e-9 of the cost's scale (the two
    sum in other orders; a wrong term differs by far more)."""
    rng = np.random.default_rng(seed)
    K, T = 30, 7
    q = np.empty((K, 2 * T, 5))
    q[..., :4] = rng.uniform(-4.2, 4.2, (K, 2 * T, 4))
    q[..., 2:4] = q[..., 0:2] + rng.normal(scale=0.4, size=(K, 2 * T, 2))  # box near
    q[..., 4] = rng.uniform(-4.0, 4.0, (K, 2 * T))
    ctrl = rng.uniform(-3.0, 3.0, (K, T, 3))
    t = Trajectory(q[:, ::2], np.zeros_like(q[:, ::2]), ctrl, np.zeros((K, T, 0)),
                   SensorLayout({}), 0.05)  # fmt: skip
    weights = CostWeights(goal_yaw=float(rng.uniform(-1, 1)))
    skill = build_skill(CostSpec(kind, {"goal": [3.75, -3.75]}), weights, ArenaConfig()).cost
    for env in (EnvState(), EnvState(0.0, {"dyn_pos": np.array([1.0, 0.5]),
                                           "dyn_vel": np.array([0.2, -0.1])})):  # fmt: skip
        got, want = skill(t, env), skill.reference(t, env)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())
