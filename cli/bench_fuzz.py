"""``m3p2i bench fuzz``: malformed payloads into every key of a running stack (bench/fuzz.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..scenarios.registry import DEFAULT_SCENARIO
from .errors import UsageError
from .output import write_json
from .scenario_args import known_scenario

__all__ = ["add_fuzz_bench_args", "cmd_fuzz"]


def add_fuzz_bench_args(bsub: Any) -> None:
    """Add ``fuzz`` to the ``bench`` subparsers ``bsub``."""
    fz = bsub.add_parser(
        "fuzz", help="malformed payloads into every key of a running realtime stack, counted"
    )
    fz.add_argument("--scenario", default=DEFAULT_SCENARIO)
    fz.add_argument("--case", default=None, help="the scenario's case (default its default)")
    fz.add_argument("--payloads", type=int, default=10_000, help="payloads to send (all keys)")
    fz.add_argument("--seed", type=int, default=0, help="the payloads' and first episode's seed")
    fz.add_argument("--rate", type=float, default=250.0, help="payloads a second")
    fz.add_argument(
        "--workers", type=int, default=1, help="rollout worker processes (their queryables too)"
    )
    fz.add_argument("--json", type=Path, help="write the report here")


def cmd_fuzz(args: argparse.Namespace) -> int:
    """Run ``bench fuzz``; print the report; exit 0 when it is ``ok``."""
    from ..bench.fuzz import run_fuzz

    scenario = known_scenario(args.scenario)
    if args.case is not None and args.case not in scenario.cases:
        raise UsageError("case", f"unknown case {args.case!r}; known: {', '.join(scenario.cases)}")
    if args.payloads < 1:
        raise UsageError("payloads", "must be >= 1")
    if args.seed < 0:
        raise UsageError("seed", "must be >= 0")
    if not 0 < args.rate <= 5000:
        raise UsageError("rate", "must be in (0, 5000] payloads a second")
    if args.workers < 0:
        raise UsageError("workers", "must be >= 0")
    doc = run_fuzz(
        scenario, payloads=args.payloads, seed=args.seed, case=args.case, rate=args.rate,
        workers=args.workers, progress=lambda line: print(line, file=sys.stderr, flush=True),
    )  # fmt: skip
    print(write_json(args.json, doc))
    return 0 if doc["ok"] else 1
