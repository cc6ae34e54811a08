"""``mujoco.rollout``'s sensordata at a step is computed in that step's forward pass,
before its integration: the backend's ``sensor[:, s-1::s]`` is one physics step (0.01 s
for pick-place) behind ``qpos`` at the same index. The controller keeps that offset:
this test shows that it moves the controller's update less than the controller's own
sampling noise does (another draw of the noise), in every pick-place speed case.

Measured when this test was written: the update moved 0.01 to 0.07 rad/s by the offset
and 0.11 to 0.22 rad/s by another draw; the ranks of the samples' total costs agree
with Spearman's rho 0.997 to 0.9995. The bound below (half the other draw's move) has
a margin of about two on the worst case measured.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from m3p2i_aip.core.m3p2i.controller import M3P2I
from m3p2i_aip.core.m3p2i.rollout import state_slices
from m3p2i_aip.core.m3p2i.temperature import importance_weights
from m3p2i_aip.core.scenario import state_message
from m3p2i_aip.core.types import Trajectory
from m3p2i_aip.scenarios.pick_place.scenario import PickPlaceScenario
from mujoco import rollout
from scipy.stats import spearmanr


def _update(scenario, bound, env, controls, groups, sensor, states):  # type: ignore[no-untyped-def]
    """The blended target of eq. 14 (temperature 1) and the samples' total costs."""
    cc = scenario.cfg.controller
    sl = state_slices(scenario.rollout_model)
    costs = np.empty(controls.shape[:2])
    for g in groups:
        part = slice(g.start, g.stop)
        q = states[part]
        traj = Trajectory(q[..., sl["qpos"]], q[..., sl["qvel"]], controls[part], sensor[part],
                          scenario.layout, cc.dt)  # fmt: skip
        costs[part] = bound.costs[g.key](traj, env)
    total = costs @ (cc.gamma ** np.arange(cc.horizon))
    w = importance_weights(total, 1.0, cc.eta_bounds).weights
    return (w[:, None, None] * controls).sum(axis=0), total


@pytest.mark.parametrize("case", ["free", "holding", "carry"])
def test_the_sensors_offset_moves_the_update_less_than_the_noise(
    pick_place: PickPlaceScenario, case: str
) -> None:
    sc = pick_place
    cc = sc.cfg.controller
    m = sc.rollout_model
    s = int(round(cc.dt / m.opt.timestep))
    T = cc.horizon
    speed = sc.speed_cases()[case]
    state = state_message(speed.world.read(), sc.name)
    bound = sc.skills(sc.sampled(speed.specs))
    state0 = sc.rollout_state(state.qpos, state.qvel, state.sim_time)
    env = sc.env(state.extras, state.sim_time)

    def roll(seed: int) -> tuple[np.ndarray, list, np.ndarray, np.ndarray]:  # type: ignore[type-arg]
        controls, groups = M3P2I(cc, seed=seed).sample(bound.alternatives)
        ctrl = np.repeat(controls, s, axis=1)
        ctrl = np.concatenate([ctrl, ctrl[:, -1:]], axis=1)  # one physics step more
        st, sd = rollout.rollout(m, mujoco.MjData(m), np.tile(state0, (len(controls), 1)), ctrl)
        return controls, groups, st[:, s - 1 : T * s : s], sd

    controls, groups, states, sd = roll(0)
    lagged, total_lagged = _update(
        sc, bound, env, controls, groups, sd[:, s - 1 : T * s : s], states
    )
    aligned, total_aligned = _update(
        sc, bound, env, controls, groups, sd[:, s : T * s + 1 : s], states
    )
    other_controls, other_groups, other_states, other_sd = roll(1)
    other, _ = _update(sc, bound, env, other_controls, other_groups,
                       other_sd[:, s - 1 : T * s : s], other_states)  # fmt: skip
    assert spearmanr(total_lagged, total_aligned).statistic > 0.99
    offset_move = np.abs(lagged - aligned).max()
    noise_move = np.abs(lagged - other).max()
    assert offset_move < 0.5 * noise_move, (offset_move, noise_move)
