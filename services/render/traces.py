"""The best rollout of each alternative: which sample it was, and its path to draw.

:class:`BestSamples` wraps an ``Evaluator``: it passes every batch through and
keeps, for each alternative, the controls (T, nu) of its lowest-cost sample
(discounted as the controller discounts, eq. 8). :class:`TraceRoller` rolls
such controls out on the scenario's rollout model from a State (as the
controller did) and returns the path of each of the scenario's trace markers,
for the video and the live view. Neither touches the controller core.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from ...core.m3p2i.controller import Evaluation, Evaluator, Group
from ...core.scenario import Scenario
from ...core.types import Array
from ...scenarios.addons import scene_view_of
from ...schemas.messages import State
from .scene import MarkerRef, resolve

__all__ = ["BestSamples", "TraceRoller", "best_controls"]

_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


def best_controls(
    controls: Array, groups: Sequence[Group], step_costs: Array, discount: Array
) -> dict[str, Array]:
    """key -> controls (T, nu) of the group's sample with the lowest discounted cost
    (``step_costs`` (M, T), ``discount`` (T,)); a group whose samples all diverged has none."""
    costs = np.where(np.isfinite(step_costs), step_costs, np.inf)
    with np.errstate(invalid="ignore"):
        total = costs @ discount
    out: dict[str, Array] = {}
    for g in groups:
        block = total[g.start : g.stop]
        if block.size == 0 or not np.isfinite(block).any():
            continue
        out[g.key] = np.array(controls[g.start + int(np.argmin(block))])
    return out


class BestSamples:
    """An evaluator that records each alternative's best sample of the last batch."""

    def __init__(self, inner: Evaluator, discount: Array) -> None:
        self.inner = inner
        self.discount = np.asarray(discount, dtype=np.float64)
        self.best: dict[str, Array] = {}

    def __call__(self, controls: Array, groups: Sequence[Group]) -> Evaluation:
        ev = self.inner(controls, groups)
        self.best = best_controls(controls, groups, ev.costs, self.discount)
        return ev


class TraceRoller:
    """Rolls controls out on the rollout model (read only) from a State; the paths of the
    scenario's trace markers, (n_markers, T + 1, 3) m, the State's own point first."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.model = scenario.rollout_model
        self.data = mujoco.MjData(self.model)
        cc = scenario.cfg.controller
        self.substeps = max(1, int(round(cc.dt / float(self.model.opt.timestep))))
        view = scene_view_of(scenario)
        self.markers: list[MarkerRef] = [resolve(self.model, m) for m in view.traces]

    def _points(self) -> Array:
        return np.stack([m.position(self.data) for m in self.markers])

    def along(self, state: State, qpos: Mapping[str, Array]) -> dict[str, Array]:
        """key -> path (n_markers, T + 1, 3) through rollout-model positions (T, nq) that
        were rolled out from ``state`` elsewhere (``controller/state``'s best)."""
        if not self.markers or not qpos:
            return {}
        m, d = self.model, self.data
        s0 = self.scenario.rollout_state(state.qpos, state.qvel, state.sim_time)
        mujoco.mj_setState(m, d, s0, _SPEC)
        mujoco.mj_kinematics(m, d)
        first = self._points()
        out: dict[str, Array] = {}
        for key, seq in qpos.items():
            rows = np.asarray(seq, dtype=np.float64)
            if rows.ndim != 2 or rows.shape[1] != m.nq:
                continue
            path = [first]
            for row in rows:
                if not np.isfinite(row).all():
                    break
                d.qpos[:] = row
                mujoco.mj_kinematics(m, d)
                path.append(self._points())
            out[key] = np.stack(path, axis=1)
        return out

    def roll(self, state: State, controls: Mapping[str, Array]) -> dict[str, Array]:
        """key -> path (n_markers, T + 1, 3) of each alternative's controls (T, nu)."""
        if not self.markers or not controls:
            return {}
        m, d = self.model, self.data
        s0 = self.scenario.rollout_state(state.qpos, state.qvel, state.sim_time)
        out: dict[str, Array] = {}
        for key, u in controls.items():
            seq = np.asarray(u, dtype=np.float64)
            mujoco.mj_setState(m, d, s0, _SPEC)
            mujoco.mj_kinematics(m, d)
            path = [self._points()]
            for t in range(seq.shape[0]):
                d.ctrl[:] = seq[t]
                for _ in range(self.substeps):
                    mujoco.mj_step(m, d)
                if not np.isfinite(d.qpos).all():
                    break
                mujoco.mj_kinematics(m, d)
                path.append(self._points())
            out[key] = np.stack(path, axis=1)
        return out
