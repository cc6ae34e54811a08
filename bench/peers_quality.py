"""``m3p2i bench peers-quality``: pytorch-mppi against ours at equal compute, in episodes.

Trial i of the case (seed ``first_seed + i``, the same start for every
method) runs through the one episode loop (``services/loop.py``) three ways:

- ``ours``: our controller with the planner (``aip``; on push-pull its two
  alternatives, push and pull);
- ``ours-<skill>``: our controller on the fixed plan ``skill`` alone (one
  alternative: half the samples of ``ours`` on push-pull);
- ``pytorch-mppi-<skill>``: pytorch-mppi (:class:`~.peers.TorchMppi`) with
  the skill's cost, as many samples per iteration as ``ours`` and one
  iteration per control period, so the same samples per second of sim time.

The rows carry success, sim time (over the successes), the scenario's table
columns and the median wall time of one iteration. Needs the ``bench`` extra.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

import numpy as np

from ..core.m3p2i.rollout import RolloutBackend
from ..core.scenario import Scenario
from ..scenarios.addons import table_of
from ..schemas.messages import ResetRequest
from ..services.loop import EpisodeResult, run_episode
from ..services.plan_sources import plan_source
from .peers import TorchMppiPolicy, torch_missing
from .progress import Progress
from .table import summarize

__all__ = ["run_peers_quality"]


def _row(scenario: Scenario, case: str, method: str, samples: int,
         results: list[EpisodeResult]) -> dict[str, Any]:  # fmt: skip
    row = summarize(table_of(scenario), case, method, results)
    row["samples_per_iteration"] = samples
    row["iteration_ms_median"] = float(np.median([r.iteration_ms_median for r in results]))
    row["times"] = [round(r.time, 3) if r.success else None for r in results]
    return row


def run_peers_quality(
    scenario: Scenario,
    trials: int = 10,
    *,
    case: str = "middle-corner",
    skill: str = "push",
    first_seed: int = 0,
    timeout: float | None = None,
    nthread: int | None = None,
    torch_lambda: float = 1.0,
) -> dict[str, Any]:
    """The benchmark's JSON document: ``rows`` (one per method) and the settings.

    ImportError with the install hint when torch or pytorch-mppi is missing;
    ValueError for an unknown case or skill.
    """
    missing = torch_missing()
    if missing is not None:
        raise ImportError(missing)
    if case not in scenario.cases:
        raise ValueError(f"case: unknown {case!r}; known: {', '.join(scenario.cases)}")
    if skill not in scenario.fixed_plans:
        raise ValueError(f"skill: unknown {skill!r}; known: {', '.join(scenario.fixed_plans)}")
    cc = scenario.cfg.controller
    n = nthread or os.cpu_count() or 1
    limit = scenario.default_timeout if timeout is None else timeout
    load_before = [round(x, 2) for x in os.getloadavg()]
    seeds = range(first_seed, first_seed + trials)
    ours_alts = 0
    results: dict[str, list[EpisodeResult]] = {}
    samples: dict[str, int] = {}
    progress = Progress(3 * trials, f"{scenario.name} peers quality", file=sys.stderr)
    backend = RolloutBackend.for_controller(scenario.rollout_model, cc, 2, n)
    try:
        for method, source in (("ours", "aip"), (f"ours-{skill}", skill)):
            results[method] = []
            for seed in seeds:
                t0 = time.perf_counter()
                request = ResetRequest(scenario=scenario.name, case=case, seed=seed)
                r = run_episode(scenario, request, plan_source(scenario, source), seed=seed,
                                timeout=limit, backend=backend)  # fmt: skip
                if method == "ours" and r.plans:
                    ours_alts = max(ours_alts, max(len(p["alternatives"]) for p in r.plans))
                results[method].append(r)
                progress.step(f"{method} seed {seed}: {'ok' if r.success else 'FAIL'} "
                              f"t={r.time:.2f}s wall={time.perf_counter() - t0:.1f}s")  # fmt: skip
            k = cc.samples_per_alternative
            samples[method] = k * (max(ours_alts, 1) if method == "ours" else 1)
        peer = f"pytorch-mppi-{skill}"
        samples[peer] = samples["ours"]
        results[peer] = []
        for seed in seeds:
            t0 = time.perf_counter()
            policy = TorchMppiPolicy(
                scenario.rollout_model, scenario.layout, cc, samples[peer], n, torch_lambda, seed
            )
            request = ResetRequest(scenario=scenario.name, case=case, seed=seed)
            try:
                r = run_episode(scenario, request, plan_source(scenario, skill), timeout=limit,
                                policy=policy, backend=backend)  # fmt: skip
            finally:
                policy.close()
            results[peer].append(r)
            progress.step(f"{peer} seed {seed}: {'ok' if r.success else 'FAIL'} "
                          f"t={r.time:.2f}s wall={time.perf_counter() - t0:.1f}s")  # fmt: skip
    finally:
        progress.close()
        backend.close()
    return {
        "scenario": scenario.name,
        "case": case,
        "skill": skill,
        "trials": trials,
        "first_seed": first_seed,
        "timeout": limit,
        "threads": n,
        "control_period": scenario.cfg.control_period,
        "horizon": cc.horizon,
        "pytorch_mppi_lambda": torch_lambda,
        "rows": [_row(scenario, case, m, samples[m], rs) for m, rs in results.items()],
        "load_average": [load_before, [round(x, 2) for x in os.getloadavg()]],
    }
