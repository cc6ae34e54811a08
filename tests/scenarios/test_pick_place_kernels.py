"""The compiled pick-place costs (kernels.py) against their numpy reference (costs.py) on
random states: every action, each grasp, with and without the stick (parked, moving,
over the arm) and the shelf, with strided arrays as the rollouts give.

Tolerance: relative 1e-9 of the term's scale. The two compute the same formulas in
other orders (the kernels one sample and step at a time), so they agree to a few ulps;
a wrong term or a wrong index differs by far more."""

from __future__ import annotations

import numpy as np
import pytest
from m3p2i_aip.core.types import CostSpec, EnvState, Trajectory
from m3p2i_aip.scenarios.pick_place import costs, kernels
from m3p2i_aip.scenarios.pick_place.scenario import PickPlaceScenario
from m3p2i_aip.scenarios.pick_place.side_grasp import SideGrasp

K, T = 24, 6


def random_traj(scenario: PickPlaceScenario, rng: np.random.Generator) -> Trajectory:
    """Sensors, joints and speeds drawn around the workspace, every second step of a
    twice-as-long batch (strided, as the backend's views are)."""
    layout = scenario.layout
    n = max(sl.stop for sl in layout.slices.values())
    sensor = np.empty((K, 2 * T, n))
    for sl in layout.slices.values():
        d = sl.stop - sl.start
        if d == 4:  # a quaternion, not always of unit norm (the costs normalise)
            q = rng.normal(size=(K, 2 * T, 4))
            sensor[..., sl] = (
                q * rng.uniform(0.9, 1.1, (K, 2 * T, 1)) / np.linalg.norm(q, axis=-1, keepdims=True)
            )
        else:
            sensor[..., sl] = rng.uniform([-0.4, -0.6, 0.95], [0.6, 0.6, 1.5], (K, 2 * T, 3))
    qpos = rng.uniform(-2.8, 2.8, (K, 2 * T, 9))
    qvel = rng.normal(scale=0.8, size=(K, 2 * T, 9))
    ctrl = np.zeros((K, T, 9))
    return Trajectory(qpos[:, ::2], qvel[:, ::2], ctrl, sensor[:, ::2], layout, 0.02)


class FixedPlanner:
    """A side-grasp planner that always plans the same grasp (for the kernels' inputs)."""

    obstacle_geoms = ("shelf_plate",)

    def __init__(self, side: SideGrasp | None, clearance: float) -> None:
        self.side, self.clearance = side, clearance

    def plan(self, *poses: object) -> SideGrasp | None:
        return self.side

    def top_clearance(self, *poses: object) -> float:
        return self.clearance


def side_grasp(rng: np.random.Generator) -> SideGrasp:
    approach = rng.normal(size=3)
    approach /= np.linalg.norm(approach)
    q = rng.uniform(-2.0, 2.0, (3, 7))
    return SideGrasp(approach, np.cross(approach, [0, 0, 1.0]), rng.normal(size=3),
                     q[0], q[1], q[2], 0.16, 3.0)  # fmt: skip


ENVS = {
    "no stick": {},
    "parked": {"stick_pos": [0.1, 0.0, 1.2], "stick_vel": [0.0, 0.0, 0.0]},
    "moving": {"stick_pos": [0.1, -0.3, 1.25], "stick_vel": [0.0, 0.1, 0.02]},
    "fast": {"stick_pos": [0.0, 0.2, 1.1], "stick_vel": [-0.3, -0.2, 0.0]},
}
SPECS = [
    CostSpec("reach", {"grasp": "top"}),
    CostSpec("reach", {"grasp": "side"}),
    CostSpec("reach", {"psi": 0.3}),
    CostSpec("pick"),
    CostSpec("prePlace"),
    CostSpec("place"),
    CostSpec("prePlace", {"collision": False}),
]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("env_name", sorted(ENVS))
def test_kernels_equal_the_numpy_reference(
    pick_place: PickPlaceScenario, seed: int, env_name: str
) -> None:
    rng = np.random.default_rng(seed)
    traj = random_traj(pick_place, rng)
    env = EnvState(0.0, {k: np.asarray(v, float) for k, v in ENVS[env_name].items()})
    side = side_grasp(rng) if seed % 2 else None  # a side reach with and without a plan
    planner = FixedPlanner(side, float(rng.uniform(-0.01, 0.02)))
    obstacles = pick_place.obstacles if seed < 2 else ()
    for spec in SPECS:
        for p in (planner, None):
            cost = costs.build_cost(spec, pick_place.weights, obstacles, p)  # type: ignore[arg-type]
            got, want = cost(traj, env), cost.reference(traj, env)
            assert got.shape == (K, T) and np.isfinite(got).all()
            scale = max(float(np.abs(want).max()), 1.0)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * scale, err_msg=spec.key)


def test_the_shared_term_is_one_value_for_the_same_weights_and_obstacles(
    pick_place: PickPlaceScenario,
) -> None:
    """Every action of one scenario carries an equal collision term: an evaluator computes
    it once for all their samples."""
    bound = pick_place.skills(
        [CostSpec("reach", {"grasp": "top"}), CostSpec("reach", {"grasp": "side"})]
    )
    first, second = bound.costs.values()
    assert first.shared is not None and first.shared == second.shared
    assert first.task != second.task


def test_sensor_indices_follow_the_layout(pick_place: PickPlaceScenario) -> None:
    ix = kernels.sensors_of(pick_place.layout)
    assert ix.ee_pos == pick_place.layout.slices["ee_pos"].start
    assert ix.flange == pick_place.layout.slices["arm_flange_pos"].start
    w = kernels.weights_of(pick_place.weights)
    assert w.stick == pick_place.weights.stick and len(w) == len(kernels.Weights._fields)
