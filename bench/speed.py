"""``m3p2i bench speed --scenario S``: controller iteration time against the physical limit.

For each of the scenario's speed cases (``speed_cases_of``: push-pull's
``free`` and ``contact``, pick-place's ``free``, ``holding`` and ``carry``;
a world placed in a state and the plan sampled there) it measures the median
controller iteration (sampling, rollouts, costs, update) and, in the same
run, the physical limit: the same rollouts by ``mujoco.rollout`` on one
thread, no Python in the loop, divided by the number of threads.

In the same rounds, interleaved with ours, it times the peers of
:mod:`.peers` on the same rollout model, state, samples and horizon:
``pytorch-mppi`` (skipped, with the reason in the JSON, without the
``bench`` extra) and ``python-loop`` (every few rounds: ``loop_iterations``
of them spread over the run). Each case's ``peers`` holds, per peer,
``iteration_ms`` (median), ``speedup`` (their iteration_ms / ours),
``iterations`` (how many were timed), ``cpu_ms`` (the median CPU time of the
process over one iteration, all threads) and ``cpu_ratio`` (their cpu_ms /
ours, ``cpu_ms_median``): on a busy machine wall times stretch with what else
runs, CPU times much less, so the two ratios together tell the work from the
waiting.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..core.m3p2i.controller import M3P2I, Alternative
from ..core.m3p2i.evaluate import LocalEvaluator
from ..core.m3p2i.rollout import RolloutBackend
from ..core.scenario import Scenario, state_message
from ..core.types import Array, CostFn, EnvState
from ..scenarios.addons import SpeedCase, speed_cases_of
from .peers import PEERS, PythonLoopEvaluator, TorchMppi, torch_missing
from .progress import Progress

__all__ = ["measure_case", "measure_controller", "run_speed"]

log = logging.getLogger("m3p2i.bench.speed")

#: Rounds before the timed ones (threads, caches and the controllers' means settle).
WARMUP = 5


def measure_controller(
    scenario: Scenario,
    alternatives: Sequence[Alternative],
    costs: Mapping[str, CostFn],
    state0: Array,
    env: EnvState,
    iterations: int,
    nthread: int,
    peers: Sequence[str] = PEERS,
    loop_iterations: int = 20,
    torch_lambda: float = 1.0,
    on_round: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Median controller iteration (ms), the physical limit and the peers, measured together.

    Each round samples one batch, times it through ``mujoco.rollout`` on one
    thread (the limit is that time / ``nthread``), then times one full
    controller iteration with ``nthread`` rollout threads; the same batch on
    the ``nthread``-thread backend alone is timed too (thread scaling). Then
    one iteration of each of ``peers`` (the python loop only every few rounds,
    ``loop_iterations`` in all). ``scenario`` gives ``cfg.controller``,
    ``rollout_model`` and ``layout``.
    """
    unknown = [p for p in peers if p not in PEERS]
    if unknown:
        raise ValueError(f"unknown peers {unknown}; known: {', '.join(PEERS)}")
    cc = scenario.cfg.controller
    ctrl = M3P2I(cc, seed=0)
    model = scenario.rollout_model
    batch = sum(ctrl.samples_of(a) for a in alternatives)
    iter_ms: list[float] = []
    limit_ms: list[float] = []
    threaded_ms: list[float] = []
    peer_ms: dict[str, list[float]] = {p: [] for p in peers}
    # CPU time of the process (all its threads): the work, whatever else the cores run
    cpu_ms: list[float] = []
    peer_cpu: dict[str, list[float]] = {p: [] for p in peers}
    peer_out: dict[str, dict[str, Any]] = {}
    loop_ctrl = M3P2I(cc, seed=0) if "python-loop" in peers else None
    loop_eval = PythonLoopEvaluator(model, scenario.layout, state0, env, costs, cc.dt)
    stride = max(1, iterations // max(1, loop_iterations))
    torch_peer: TorchMppi | None = None
    if "pytorch-mppi" in peers:
        missing = torch_missing()
        if missing is None:
            first = alternatives[0]
            torch_peer = TorchMppi(
                model, scenario.layout, cc, first, costs[first.key], batch, nthread,
                lambda_=torch_lambda,
            )  # fmt: skip
        else:
            log.warning("bench speed: the pytorch-mppi peer is skipped: %s", missing)
            peer_out["pytorch-mppi"] = {"skipped": missing}
    try:
        with (
            RolloutBackend(model, cc.horizon, cc.dt, batch, nthread) as backend,
            RolloutBackend(model, cc.horizon, cc.dt, batch, 1) as single,
        ):
            evaluator = LocalEvaluator(backend, scenario.layout, state0, env, costs)
            for i in range(iterations + WARMUP):
                timed = i >= WARMUP
                controls, _ = ctrl.sample(alternatives)
                t0 = time.perf_counter()
                single.run(state0, controls)
                t1 = time.perf_counter()
                backend.run(state0, controls)
                t2, c2 = time.perf_counter(), time.process_time()
                res = ctrl.step(alternatives, evaluator)
                t3, c3 = time.perf_counter(), time.process_time()
                if timed:
                    limit_ms.append((t1 - t0) * 1e3 / nthread)
                    threaded_ms.append((t2 - t1) * 1e3)
                    iter_ms.append((t3 - t2) * 1e3)
                    cpu_ms.append((c3 - c2) * 1e3)
                if not np.isfinite(res.command).all():
                    raise RuntimeError("non-finite command in the speed benchmark")
                if on_round is not None:
                    on_round()
                if torch_peer is not None:
                    t0, c0 = time.perf_counter(), time.process_time()
                    torch_peer.command(state0, env)
                    if timed:
                        peer_ms["pytorch-mppi"].append((time.perf_counter() - t0) * 1e3)
                        peer_cpu["pytorch-mppi"].append((time.process_time() - c0) * 1e3)
                if loop_ctrl is not None and (i < WARMUP or (i - WARMUP) % stride == 0):
                    t0, c0 = time.perf_counter(), time.process_time()
                    loop_ctrl.step(alternatives, loop_eval)
                    if timed:
                        peer_ms["python-loop"].append((time.perf_counter() - t0) * 1e3)
                        peer_cpu["python-loop"].append((time.process_time() - c0) * 1e3)
    finally:
        if torch_peer is not None:
            torch_peer.close()
    it = float(np.median(iter_ms))
    lim = float(np.median(limit_ms))
    thr = float(np.median(threaded_ms))
    cpu = float(np.median(cpu_ms))
    for name, times in peer_ms.items():
        if times:
            med = float(np.median(times))
            their_cpu = float(np.median(peer_cpu[name]))
            peer_out[name] = {
                "iteration_ms": round(med, 3),
                "speedup": round(med / it, 3),
                "iterations": len(times),
                "cpu_ms": round(their_cpu, 3),
                "cpu_ratio": round(their_cpu / cpu, 3) if cpu > 0 else None,
            }
    return {
        "iteration_ms_median": round(it, 3),
        "limit_ms": round(lim, 3),
        "ratio_to_limit": round(it / lim, 3),
        "hz": round(1000.0 / it, 2),
        # the same rollouts on `nthread` threads alone: how far the threads scale here
        "rollouts_threaded_ms": round(thr, 3),
        "ratio_to_threaded_rollouts": round(it / thr, 3),
        "cpu_ms_median": round(cpu, 3),
        "samples": batch,
        "peers": {p: peer_out[p] for p in peers if p in peer_out},
    }


def measure_case(
    scenario: Scenario, case: SpeedCase, iterations: int, nthread: int, **peer_opts: Any
) -> dict[str, Any]:
    """Median iteration ms, limit ms, their ratio and the peers for one speed case
    (``peer_opts``: :func:`measure_controller`'s ``peers``, ``loop_iterations``,
    ``torch_lambda``)."""
    state = state_message(case.world.read(), scenario.name)
    bound = scenario.skills(scenario.sampled(case.specs))
    state0 = scenario.rollout_state(state.qpos, state.qvel, state.sim_time)
    env = scenario.env(state.extras, state.sim_time)
    out = measure_controller(
        scenario, bound.alternatives, bound.costs, state0, env, iterations, nthread, **peer_opts
    )
    return {**out, "alternatives": len(bound.alternatives)}


def run_speed(
    scenario: Scenario,
    iterations: int = 100,
    nthread: int | None = None,
    peers: Sequence[str] = PEERS,
    loop_iterations: int = 20,
    torch_lambda: float = 1.0,
) -> dict[str, Any]:
    """The benchmark's JSON document (see the module docstring); ``load_average`` is the
    machine's 1, 5 and 15 min load before and after the run."""
    n = nthread or os.cpu_count() or 1
    cc = scenario.cfg.controller
    load_before = [round(x, 2) for x in os.getloadavg()]
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "samples_per_alternative": cc.samples_per_alternative,
        "horizon": cc.horizon,
        "dt": cc.dt,
        "rollout_timestep": float(scenario.rollout_model.opt.timestep),
        "threads": n,
        "cores": os.cpu_count() or 1,
    }
    cases = speed_cases_of(scenario)
    progress = Progress(
        len(cases) * (iterations + WARMUP), f"bench speed {scenario.name}", file=sys.stderr,
        every=5.0,
    )  # fmt: skip
    for name, case in cases.items():
        out[name] = measure_case(
            scenario, case, iterations, n, peers=peers, loop_iterations=loop_iterations,
            torch_lambda=torch_lambda, on_round=lambda name=name: progress.step(name),
        )  # fmt: skip
    progress.close()
    out["load_average"] = [load_before, [round(x, 2) for x in os.getloadavg()]]
    return out
