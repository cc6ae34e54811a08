"""``m3p2i bench soak``: realtime episodes back to back on one stack, for minutes.

One supervised realtime stack (``bench/live.py``) runs episodes of one case
with seeds ``first_seed``, ``first_seed + 1``, ... until ``minutes`` have passed
(the episode running then is finished). The report:

- ``episodes``, ``successes``, ``failures`` (each failed episode's seed and end, and
  in ``detail`` the scenario's result fields, the controller's rate and its last plans);
- ``lost``: messages missing by sequence number in every stream this process
  receives (States, Commands, Observations, Plans, each service's Health; Zenoh
  delivers them reliably over TCP), with ``lost_by_stream``, and what this
  process's own queues dropped (``bench_queue_dropped``, not losses of the stack);
- ``minutes``: per minute of wall time, the controller's rate from the intervals
  between its commands within an episode: ``hz_p50`` (1 / the median interval)
  and ``hz_p99`` (1 / the 99th percentile interval: the rate held 99 % of the time);
- ``rss_kib``: every process's resident memory at the end of the first minute
  and its largest since (the router is a process of its own here; this process,
  which keeps what it receives, is not counted); ``rss_growth_max``: the
  largest relative growth of any process after the first minute (a restarted
  process counts from its restart);
- ``restarts``: services that had to be restarted.

``ok`` when every episode succeeded, nothing was lost and ``rss_growth_max`` is
at most :data:`RSS_GROWTH_MAX`.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Any, Final

import numpy as np

from ..core.scenario import Scenario
from .live import LiveStack, rss_kib

__all__ = ["RSS_GROWTH_MAX", "run_soak"]

#: The soak's memory bound: the largest relative RSS growth after the first minute.
RSS_GROWTH_MAX: Final[float] = 0.05
#: Seconds between memory samples.
RSS_EVERY_S: Final[float] = 5.0


def _rates(intervals: list[float]) -> dict[str, float | int]:
    if not intervals:
        return {"commands": 0, "hz_p50": 0.0, "hz_p99": 0.0}
    arr = np.asarray(intervals)
    return {
        "commands": len(intervals) + 1,
        "hz_p50": round(1.0 / float(np.percentile(arr, 50)), 2),
        "hz_p99": round(1.0 / float(np.percentile(arr, 99)), 2),
    }


class _Memory:
    """RSS samples of the stack's processes (the router's too), a thread of its own."""

    def __init__(self, live: LiveStack, first_minute_end: float) -> None:
        self.live = live
        self.first_end = first_minute_end
        self.base: dict[str, tuple[int, int]] = {}  # name -> (pid, KiB at its baseline)
        self.peak: dict[str, int] = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="soak:rss", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(RSS_EVERY_S):
            self.sample()

    def sample(self) -> None:
        if time.monotonic() < self.first_end:
            return
        pids = self.live.pids()
        for name, pid in pids.items():
            kib = rss_kib(pid)
            if kib is None:
                continue
            base = self.base.get(name)
            if base is None or base[0] != pid:  # first sample after minute one, or restarted
                self.base[name] = (pid, kib)
                self.peak[name] = kib
                continue
            self.peak[name] = max(self.peak[name], kib)

    def report(self) -> tuple[dict[str, dict[str, int]], float]:
        self.stop.set()
        self.thread.join(timeout=RSS_EVERY_S + 1)
        self.sample()
        table = {
            n: {"first_minute": b, "max_after": self.peak[n]} for n, (_, b) in self.base.items()
        }
        growth = max(
            ((self.peak[n] - b) / b for n, (_, b) in self.base.items() if b > 0), default=0.0
        )
        return table, round(growth, 4)


def _failure_detail(result: dict[str, Any]) -> dict[str, Any]:
    """A failed episode's own figures (the scenario's result fields, the controller's
    rate, its wall time) and its last plans, without the rest of the result."""
    skip = {"scenario", "case", "success", "time", "end", "config", "plans"}
    detail = {k: v for k, v in result.items() if k not in skip}
    detail["last_plans"] = result.get("plans", [])[-3:]
    detail["wall_s"] = result.get("config", {}).get("wall_s")
    return detail


def run_soak(
    scenario: Scenario,
    *,
    minutes: float,
    case: str | None = None,
    first_seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run realtime episodes of ``case`` back to back for ``minutes``; the report."""
    case = case or scenario.default_case
    say = progress or (lambda line: print(line, flush=True))
    with LiveStack(scenario, seed=first_seed, external_router=True) as live:
        rec = live.recorder
        assert rec is not None and live.bus is not None
        t0 = time.monotonic()
        end = t0 + 60.0 * minutes
        memory = _Memory(live, t0 + min(60.0, 30.0 * minutes))
        episodes: list[dict[str, Any]] = []
        seed = first_seed
        while time.monotonic() < end:
            try:
                result = live.episode(case, seed)
                episodes.append({"seed": seed, "success": bool(result["success"]),
                                 "time": result["time"], "end": result["end"]})  # fmt: skip
                if not result["success"]:  # what it ended in, to look into it later
                    episodes[-1]["detail"] = _failure_detail(result)
            except Exception as exc:  # a failed episode is the report's, not a crash
                episodes.append({"seed": seed, "success": False, "time": None,
                                 "end": f"{type(exc).__name__}: {exc}"})  # fmt: skip
            last = episodes[-1]
            say(
                f"soak {(time.monotonic() - t0) / 60:5.1f} min: episode {len(episodes)} seed "
                f"{seed} {'success' if last['success'] else 'FAILED: ' + str(last['end'])} "
                f"t={last['time']}"
            )
            seed += 1
        rss, growth = memory.report()
        with rec.lock:
            commands = list(rec.commands)
            lost_by = dict(rec.gaps)
            seq_restarts = dict(rec.restarts)
        minute_intervals: dict[int, list[float]] = {}
        for a, b in zip(commands, commands[1:], strict=False):
            if a.msg.episode == b.msg.episode:
                minute_intervals.setdefault(int((b.at - t0) // 60), []).append(b.at - a.at)
        queue_dropped = sum(s.dropped for s in live.bus.stats.snapshot().values())
        restarts = live.stack.restarts
    successes = sum(e["success"] for e in episodes)
    lost = sum(lost_by.values())
    return {
        "benchmark": "soak",
        "scenario": scenario.name,
        "case": case,
        "minutes_asked": minutes,
        "wall_minutes": round((time.monotonic() - t0) / 60.0, 2),
        "episodes": len(episodes),
        "successes": successes,
        "failures": [e for e in episodes if not e["success"]],
        "lost": lost,
        "lost_by_stream": lost_by,
        "sequence_restarts": seq_restarts,
        "bench_queue_dropped": queue_dropped,
        "minutes": [{"minute": m + 1, **_rates(iv)} for m, iv in sorted(minute_intervals.items())],
        "rss_kib": rss,
        "rss_growth_max": growth,
        "restarts": restarts,
        "cpu_count": os.cpu_count(),
        "ok": successes == len(episodes) and lost == 0 and growth <= RSS_GROWTH_MAX,
    }
