"""Local evaluation: rollouts on the backend's threads, each chunk costed on the thread
that rolled it out.

One cost evaluation an iteration over every sample of every alternative: a chunk of
the batch is split into its alternatives' parts, each part's own cost is computed on
it, and the terms that do not depend on the alternative (a :class:`SplitCost`'s
``shared``) once over all consecutive parts that share them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ..types import Array, CostFn, EnvState, SensorLayout, SplitCost, Trajectory
from .controller import Evaluation, Group
from .rollout import RolloutBackend, RolloutOutput


def _parts(cost: CostFn) -> tuple[CostFn, CostFn | None]:
    """(its own term, its shared term or None) of a cost."""
    if isinstance(cost, SplitCost):
        return cost.task, cost.shared
    return cost, None


class LocalEvaluator:
    """An ``Evaluator`` bound to one initial state, environment and cost set.

    state0: (nstate,) rollout-model state; costs: alternative key -> CostFn.
    Diverged samples get +inf at every step, so they take no weight.
    ``Evaluation.cost_s`` is the cost time of all threads over the thread count (what
    the costs add to the iteration when they run in parallel); ``rollout_s`` the rest
    of the evaluation's wall time.
    """

    def __init__(
        self,
        backend: RolloutBackend,
        layout: SensorLayout,
        state0: Array,
        env: EnvState,
        costs: Mapping[str, CostFn],
    ) -> None:
        self.backend = backend
        self.layout = layout
        self.state0 = state0
        self.env = env
        self.costs = costs

    def __call__(self, controls: Array, groups: Sequence[Group]) -> Evaluation:
        t0 = time.perf_counter()
        step_costs = np.empty(controls.shape[:2])
        lock = threading.Lock()
        cost_time = [0.0]
        chunk = self._chunk_fn(controls, groups, step_costs, lock, cost_time)
        out = self.backend.run(self.state0, controls, chunk)
        step_costs[out.diverged] = np.inf
        step_costs[~np.isfinite(step_costs)] = np.inf
        elapsed = time.perf_counter() - t0
        cost_s = cost_time[0] / self.backend.nthread
        return Evaluation(costs=step_costs, rollout_s=max(elapsed - cost_s, 0.0), cost_s=cost_s)

    def _chunk_fn(
        self,
        controls: Array,
        groups: Sequence[Group],
        step_costs: Array,
        lock: threading.Lock,
        cost_time: list[float],
    ) -> Callable[[int, int, RolloutOutput], None]:
        parts = {g.key: _parts(self.costs[g.key]) for g in groups}

        def on_chunk(a: int, b: int, out: RolloutOutput) -> None:
            t0 = time.perf_counter()

            def traj(start: int, stop: int) -> Trajectory:
                sl = slice(start - a, stop - a)
                return Trajectory(
                    qpos=out.qpos[sl],
                    qvel=out.qvel[sl],
                    ctrl=controls[start:stop],
                    sensor=out.sensor[sl],
                    layout=self.layout,
                    dt=self.backend.dt,
                )

            run: tuple[CostFn, int, int] | None = None  # a shared term over [start, stop)
            for g in groups:
                start, stop = max(g.start, a), min(g.stop, b)
                if start >= stop:
                    continue
                own, shared = parts[g.key]
                step_costs[start:stop] = own(traj(start, stop), self.env)
                if run is not None and (shared is None or shared != run[0]):
                    step_costs[run[1] : run[2]] += run[0](traj(run[1], run[2]), self.env)
                    run = None
                if shared is not None:
                    run = (shared, run[1] if run is not None else start, stop)
            if run is not None:
                step_costs[run[1] : run[2]] += run[0](traj(run[1], run[2]), self.env)
            with lock:
                cost_time[0] += time.perf_counter() - t0

        return on_chunk
