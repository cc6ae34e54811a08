"""Rollout throughput of the worker pool through 1 and through N local worker processes.

The push-pull default batch (its first speed case: 2 alternatives x 200 samples, T = 15) is
evaluated again and again by a :class:`~m3p2i_aip.services.m3p2i.pool.WorkerPool`
with no local threads, so every sample goes to remote ``worker`` processes
(``m3p2i serve worker``, one rollout thread each). The
processes and the pool talk through a Zenoh router running in this process on
an explicit loopback port, multicast scouting off. Every wait is bounded.

Two figures per worker count:
  * ``split``: one batch at a time, split across the workers by the pool
    (what the controller does each iteration: latency-bound);
  * ``saturated``: every worker kept busy with whole batches, one request in
    flight per worker (the capacity the processes add).

Run: ``python -m m3p2i_aip.bench.pool --workers 2 --seconds 5``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from ..core.m3p2i.controller import M3P2I
from ..core.scenario import Scenario, state_message
from ..scenarios.addons import speed_cases_of
from ..scenarios.registry import DEFAULT_SCENARIO, get_scenario
from ..schemas.keys import worker_key
from ..schemas.messages import RolloutGroup, RolloutRequest, RolloutResult
from ..services.m3p2i.node import scenario_spec
from ..services.m3p2i.pool import PoolConfig, WorkerPool
from ..services.runtime import Bus, Router, load_settings, open_bus
from .progress import Progress

__all__ = ["measure_pool_throughput", "main"]

log = logging.getLogger("m3p2i.bench.pool")

_START_TIMEOUT_S = 30.0
_STOP_TIMEOUT_S = 5.0


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@contextmanager
def _workers(endpoint: str, pool: str, n: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """Start ``n`` worker processes (1 thread each); stop them on exit (bounded)."""
    procs: list[subprocess.Popen[bytes]] = []
    env = dict(os.environ, M3P2I_MULTICAST_SCOUTING="false")
    try:
        for i in range(n):
            cmd = [
                sys.executable, "-m", "m3p2i_aip.cli.main", "serve", "worker",
                "--mode", "client", "--connect", endpoint, "--robot", "bench",
                "--id", f"w{i}", "--pool", pool, "--threads", "1", "--log-level", "WARNING",
            ]  # fmt: skip
            procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL))
        yield procs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=_STOP_TIMEOUT_S)


def _problem(scenario: Scenario) -> dict[str, Any]:
    """The batch of the scenario's first speed case (push-pull: ``free``, push + pull)."""
    case = next(iter(speed_cases_of(scenario).values()))
    state = state_message(case.world.read(), scenario.name)
    state0 = scenario.rollout_state(state.qpos, state.qvel, state.sim_time)
    specs = scenario.sampled(case.specs)
    bound = scenario.skills(specs)
    env = scenario.env(state.extras, state.sim_time)
    controls, groups = M3P2I(scenario.cfg.controller, seed=1).sample(bound.alternatives)
    return {
        "state0": state0,
        "env": env,
        "bound": bound,
        "specs": {s.key: s for s in specs},
        "controls": controls,
        "groups": groups,
    }


def _split_rate(bus: Bus, scenario: Scenario, pool_name: str, n: int, seconds: float,
                prob: dict[str, Any]) -> dict[str, float]:  # fmt: skip
    """Batches split by the pool, one at a time: samples/s and iteration ms."""
    ccfg = scenario.cfg.controller
    cfg = PoolConfig(pool=pool_name, local_threads=0, deadline_s=1.0, min_remote_samples=1)
    with WorkerPool(
        bus, scenario.rollout_model, scenario.layout, ccfg.horizon, ccfg.dt, cfg
    ) as pool:
        if not pool.wait_for_workers(n, timeout=_START_TIMEOUT_S):
            raise RuntimeError(f"only {len(pool.workers)} of {n} workers came up")
        pool.bind(prob["state0"], prob["env"], prob["bound"].costs, prob["specs"],
                  scenario_spec(scenario))  # fmt: skip
        controls, groups = prob["controls"], prob["groups"]
        for _ in range(5):  # warm-up: workers build the scenario, capacities settle
            pool(controls, groups)
        samples, times = 0, []
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            t0 = time.perf_counter()
            pool(controls, groups)
            times.append(time.perf_counter() - t0)
            samples += len(controls) - pool.last_dropped
        elapsed = float(np.sum(times))
        return {
            "samples_per_s": samples / elapsed,
            "iteration_ms_median": float(np.median(times) * 1e3),
            "dropped": float(pool.dropped_samples),
        }


def _saturated_rate(bus: Bus, scenario: Scenario, pool_name: str, n: int, seconds: float,
                    prob: dict[str, Any]) -> float:  # fmt: skip
    """Whole batches, one request in flight per worker: total samples/s."""
    controls = prob["controls"]
    groups = []
    for g in prob["groups"]:
        spec = prob["specs"][g.key]
        groups.append(RolloutGroup(key=g.key, cost=spec.action, cost_params=dict(spec.params),
                                   start=g.start, stop=g.stop))  # fmt: skip
    counter = iter(range(1 << 62))

    def send(wid: str) -> Any:
        req = RolloutRequest(
            request_id=f"b{next(counter)}",
            scenario=scenario_spec(scenario),
            initial_state=prob["state0"],
            controls=controls,
            groups=groups,
            env=dict(prob["env"].values),
            deadline=time.time() + 5.0,
        )
        return bus.get_async(worker_key(pool_name, wid), req, RolloutResult, timeout=5.0)

    wids = [f"w{i}" for i in range(n)]
    for wid in wids:  # warm-up
        send(wid).result()
    inflight = {wid: send(wid) for wid in wids}
    samples = 0
    t0 = time.perf_counter()
    t_end = t0 + seconds
    while inflight:
        for wid, pending in list(inflight.items()):
            if not pending.done():
                continue
            if pending.result(timeout=0.0):
                samples += len(controls)
            if time.perf_counter() < t_end:
                inflight[wid] = send(wid)
            else:
                del inflight[wid]
        time.sleep(0.0005)
    return samples / (time.perf_counter() - t0)


def measure_pool_throughput(workers: int = 2, seconds: float = 3.0) -> dict[str, Any]:
    """Rollout throughput (samples/s) through 1 and through ``workers`` worker processes.

    Args:
        workers: the larger worker count (>= 1).
        seconds: measuring time per configuration and mode, s.

    Returns:
        ``{"workers", "batch", "horizon", "cpu_count", "split": {"1": {...},
        "<n>": {...}, "ratio"}, "saturated": {"1": sps, "<n>": sps, "ratio"}}``
        where the per-count entries of ``split`` hold ``samples_per_s``,
        ``iteration_ms_median`` and ``dropped``.
    """
    if workers < 1:
        raise ValueError("workers must be >= 1")
    if seconds <= 0:
        raise ValueError("seconds must be > 0")
    scenario = get_scenario(DEFAULT_SCENARIO)
    prob = _problem(scenario)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    counts = sorted({1, workers})
    split: dict[str, Any] = {}
    saturated: dict[str, Any] = {}
    with Router.on(endpoint):
        bus = open_bus(
            load_settings(
                overrides={
                    "mode": "client",
                    "connect": [endpoint],
                    "multicast_scouting": False,
                    "service_id": "bench",
                    "robot": "bench",
                }  # fmt: skip
            )
        )
        progress = Progress(2 * len(counts), "bench pool", file=sys.stderr)
        try:
            for n in counts:
                pool_name = f"bench{n}"
                with _workers(endpoint, pool_name, n):
                    split[str(n)] = _split_rate(bus, scenario, pool_name, n, seconds, prob)
                    progress.step(f"{n} worker(s), split: {split[str(n)]['samples_per_s']:.0f}/s")
                    saturated[str(n)] = _saturated_rate(bus, scenario, pool_name, n, seconds, prob)
                    progress.step(f"{n} worker(s), saturated: {saturated[str(n)]:.0f}/s")
                log.info("%d worker(s): split %s, saturated %.0f samples/s", n, split[str(n)],
                         saturated[str(n)])  # fmt: skip
        finally:
            progress.close()
            bus.close()
    hi = str(workers)
    split["ratio"] = split[hi]["samples_per_s"] / split["1"]["samples_per_s"]
    saturated["ratio"] = saturated[hi] / saturated["1"]
    return {
        "workers": workers,
        "batch": len(prob["controls"]),
        "horizon": scenario.cfg.controller.horizon,
        "cpu_count": os.cpu_count(),
        "split": split,
        "saturated": saturated,
    }


def main(argv: list[str] | None = None) -> int:
    """Print :func:`measure_pool_throughput` as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    result = measure_pool_throughput(args.workers, args.seconds)
    sys.stdout.write(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
