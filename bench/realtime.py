"""``m3p2i bench realtime``: realtime episodes over the stack against the same in process.

For each case (``case`` or ``case:option=value+...``, e.g. ``reactive:stick=true``)
the benchmark first runs the in-process lock-step episode of every seed
(``services/loop.py``, all cores, nothing else running) for the controller's
rate on this host, then the realtime episodes over one supervised stack
(``bench/live.py``; with ``remote_bridge`` the bridge runs in its own network
namespace across a veth link, as a robot's computer joins). Run ``i`` of a
case uses seed ``first_seed + i`` in both.

A row per case: ``runs``, ``successes``, ``time_mean`` (sim s of the successful
runs), ``hz_p50`` / ``hz_p10`` (1 / the median and the 90th percentile of the
intervals between the controller's commands within each run: the rate it holds
half and 90 % of the time), ``inprocess_hz_p50`` (the median of the in-process
runs' rates), ``paced_hz`` (1 / the scenario's control period: in realtime the
controller, by default (``--iterate period``), starts an iteration at most once a
period, so it never runs faster than this, while lock-step runs as fast as the
host allows), ``reference_hz`` (the lesser of the two: the
rate the in-process controller would hold if it were paced like the realtime one)
and the ratios ``hz_p50_ratio`` / ``hz_p10_ratio`` to it (the targets), with
``inprocess_ratio_p50`` (``hz_p50`` over the unpaced in-process rate, for
reference), ``latency_p50_ms`` / ``latency_p99_ms`` (the
bridge's command latency, from the States' ``command_latency``), ``phases_ms``
(the controller's iteration time by phase, the median of ``controller/state``
samples), ``cpu`` (each service's CPU during the episodes, in cores: CPU seconds from
/proc over wall seconds; ``up`` is the benchmark's own process, which holds the router,
the recorder and the follower, as ``m3p2i up`` does) with ``cpu_beside_controller``
(every one but the controller's, summed) and the host's physical limit (``bench
speed``'s, ms per iteration).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Sequence
from contextlib import ExitStack
from typing import Any, Final

import numpy as np
from pydantic import JsonValue

from ..core.scenario import FieldError, Scenario
from ..schemas.messages import ResetRequest
from ..services.loop import run_episode
from ..services.plan_sources import plan_source
from .live import LiveStack
from .netns import netns_unavailable, veth_namespace
from .progress import Progress

__all__ = ["HZ_P10_RATIO", "HZ_P50_RATIO", "parse_case", "run_realtime"]

#: The targets: realtime rates as fractions of the in-process lock-step rate.
HZ_P50_RATIO: Final[float] = 0.85
HZ_P10_RATIO: Final[float] = 0.7
#: Seconds between ``controller/state`` samples for the phases.
PHASE_EVERY_S: Final[float] = 0.5


def parse_case(scenario: Scenario, text: str) -> tuple[str, dict[str, JsonValue]]:
    """``case`` or ``case:key=value+...`` (values JSON, else strings) -> (case, options);
    :class:`FieldError` naming ``cases`` for an unknown case or option."""
    case, _, rest = text.partition(":")
    if case not in scenario.cases:
        raise FieldError("cases", f"unknown case {case!r}; known: {', '.join(scenario.cases)}")
    options: dict[str, JsonValue] = {}
    for item in filter(None, rest.split("+")):
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise FieldError("cases", f"expected key=value after {case}:, got {item!r}")
        try:
            options[key] = json.loads(raw)
        except ValueError:
            options[key] = raw
    scenario.check_request(ResetRequest(scenario=scenario.name, case=case, seed=0, options=options))
    return case, options


def _rates(intervals: Sequence[float]) -> tuple[float, float]:
    if not intervals:
        return 0.0, 0.0
    arr = np.asarray(intervals)
    return (
        round(1.0 / float(np.percentile(arr, 50)), 2),
        round(1.0 / float(np.percentile(arr, 90)), 2),
    )


class _Phases:
    """``controller/state``'s iteration timings, sampled on a thread of its own."""

    def __init__(self, live: LiveStack) -> None:
        self.live = live
        self.samples: list[dict[str, float]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="realtime:phases", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(PHASE_EVERY_S):
            cs = self.live.controller_state(timeout=0.3)
            if cs is not None and cs.rate_hz > 0:
                self.samples.append(dict(cs.timings_ms))

    def medians(self) -> dict[str, float]:
        self.stop.set()
        self.thread.join(timeout=2.0)
        keys = {k for s in self.samples for k in s if not k.startswith("pool.")}
        return {
            k: round(float(np.median([s[k] for s in self.samples if k in s])), 2)
            for k in sorted(keys)
        }


def _inprocess_hz(scenario: Scenario, case: str, options: dict[str, JsonValue],
                  seed: int) -> float:  # fmt: skip
    request = ResetRequest(scenario=scenario.name, case=case, seed=seed, options=options)
    result = run_episode(scenario, request, plan_source(scenario))
    return float(result.controller_hz_median)


def run_realtime(
    scenario: Scenario,
    *,
    cases: Sequence[str] | None = None,
    runs: int = 10,
    first_seed: int = 0,
    remote_bridge: bool = False,
    limit_ms: float | None = None,
    controller_args: Sequence[str] = (),
) -> dict[str, Any]:
    """Every case's realtime rows (see the module); ``limit_ms``: the host's physical
    limit from ``bench speed`` to report beside them (None: not measured);
    ``controller_args``: more options of the stack's controller (``--iterate state``)."""
    parsed = [parse_case(scenario, c) for c in (cases or (scenario.default_case,))]
    if remote_bridge and (why := netns_unavailable()) is not None:
        raise FieldError("remote-bridge", why)
    paced = 1.0 / float(scenario.cfg.control_period)  # the realtime controller's ceiling
    total = len(parsed) * runs * 2
    progress = Progress(total, f"bench realtime {scenario.name}", every=0.0)
    inprocess: dict[int, list[float]] = {}
    for i, (case, options) in enumerate(parsed):
        inprocess[i] = []
        for r in range(runs):
            hz = _inprocess_hz(scenario, case, options, first_seed + r)
            inprocess[i].append(hz)
            progress.step(f"{case} in process seed {first_seed + r}: {hz:.1f} Hz")
    rows: list[dict[str, Any]] = []
    with ExitStack() as stack:
        link = stack.enter_context(veth_namespace("m3p2i-rt")) if remote_bridge else None
        # the paced States are enough for the latencies, and keep this process (the
        # router, the follower) at what ``m3p2i up``'s costs
        live = stack.enter_context(
            LiveStack(
                scenario,
                bridge_link=link,
                seed=first_seed,
                paced_states=True,
                controller_args=tuple(controller_args),
            )
        )
        rec = live.recorder
        assert rec is not None
        for i, (case, options) in enumerate(parsed):
            label = cases[i] if cases else case
            phases = _Phases(live)
            intervals: list[float] = []
            latencies: list[float] = []
            results: list[dict[str, Any]] = []
            cpu: dict[str, float] = {}
            wall = 0.0
            for r in range(runs):
                seed = first_seed + r
                t0 = time.monotonic()
                cpu0 = live.cpu_seconds()
                try:
                    res = live.episode(case, seed, options=options)
                except Exception as exc:  # the row counts it as a failed run
                    res = {"success": False, "time": None, "end": f"{type(exc).__name__}: {exc}"}
                results.append(res)
                wall += time.monotonic() - t0
                for name, used in live.cpu_seconds().items():
                    if name in cpu0:
                        cpu[name] = cpu.get(name, 0.0) + used - cpu0[name]
                end = res.get("time") or float("inf")  # to the episode's end, not after
                cmds = [a for a in rec.after("commands", t0) if a.msg.for_sim_time <= end]
                for a, b in zip(cmds, cmds[1:], strict=False):
                    if a.msg.episode == b.msg.episode:
                        intervals.append(b.at - a.at)
                latencies += [
                    a.msg.command_latency * 1e3
                    for a in rec.after("states", t0)
                    if a.msg.command_latency is not None
                ]
                progress.step(
                    f"{label} realtime seed {seed}: "
                    f"{'success' if res['success'] else 'FAILED ' + str(res.get('end'))} "
                    f"t={res.get('time')}"
                )
            hz50, hz10 = _rates(intervals)
            ok_times = [r["time"] for r in results if r["success"]]
            unpaced = float(np.median(inprocess[i])) if inprocess[i] else 0.0
            ref = min(unpaced, paced)
            rows.append({
                "case": label,
                "runs": runs,
                "successes": len(ok_times),
                "time_mean": round(float(np.mean(ok_times)), 3) if ok_times else None,
                "hz_p50": hz50,
                "hz_p10": hz10,
                "inprocess_hz_p50": round(unpaced, 2),
                "paced_hz": round(paced, 2),
                "reference_hz": round(ref, 2),
                "hz_p50_ratio": round(hz50 / ref, 3) if ref else None,
                "hz_p10_ratio": round(hz10 / ref, 3) if ref else None,
                "inprocess_ratio_p50": round(hz50 / unpaced, 3) if unpaced else None,
                "latency_p50_ms": round(float(np.percentile(latencies, 50)), 1)
                if latencies else None,
                "latency_p99_ms": round(float(np.percentile(latencies, 99)), 1)
                if latencies else None,
                "phases_ms": phases.medians(),
                "cpu": {k: round(v / wall, 3) for k, v in sorted(cpu.items())} if wall else {},
                "cpu_beside_controller": round(
                    sum(v for k, v in cpu.items() if k != "m3p2i") / wall, 3
                ) if wall else None,
                "failures": [
                    {"seed": first_seed + k, "end": r.get("end")}
                    for k, r in enumerate(results) if not r["success"]
                ],
            })  # fmt: skip
    progress.close()
    met = all(
        row["successes"] == row["runs"]
        and (row["hz_p50_ratio"] or 0) >= HZ_P50_RATIO
        and (row["hz_p10_ratio"] or 0) >= HZ_P10_RATIO
        for row in rows
    )
    return {
        "benchmark": "realtime",
        "scenario": scenario.name,
        "runs": runs,
        "first_seed": first_seed,
        "remote_bridge": remote_bridge,
        "cpu_count": os.cpu_count(),
        "limit_ms": limit_ms,
        "targets": {"hz_p50_ratio": HZ_P50_RATIO, "hz_p10_ratio": HZ_P10_RATIO},
        "rows": rows,
        "targets_met": met,
    }
