"""``m3p2i bench faults`` and ``m3p2i bench soak``: the benchmarks that run a live stack."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from ..core.scenario import FieldError
from ..scenarios.registry import DEFAULT_SCENARIO
from .errors import UsageError
from .output import write_json
from .scenario_args import known_scenario

__all__ = ["LIVE_BENCHES", "add_live_bench_args", "cmd_live_bench"]

#: The ``bench`` subcommands of this module.
LIVE_BENCHES = ("faults", "soak", "realtime")


def add_live_bench_args(bsub: Any) -> None:
    """Add ``faults``, ``soak`` and ``realtime`` to the ``bench`` subparsers ``bsub``."""
    from ..bench.faults import FAULTS

    fa = bsub.add_parser("faults", help="inject faults into running realtime episodes")
    fa.add_argument("--scenario", default=DEFAULT_SCENARIO)
    fa.add_argument("--case", default=None, help="the scenario's case (default its default)")
    fa.add_argument("--seed", type=int, default=0)
    fa.add_argument(
        "--faults", default=",".join(FAULTS), help=f"comma list (default all: {','.join(FAULTS)})"
    )
    fa.add_argument(
        "--inject-after", type=float, default=1.5, help="s after the first command (default 1.5)"
    )
    fa.add_argument("--json", type=Path, help="write the rows here")
    fa.add_argument(
        "--markdown", type=Path,
        help="write the table here (docs/reliability.md: between its markers, the rest stays)",
    )  # fmt: skip
    fa.add_argument(
        "--from-json", type=Path, help="only render --markdown from this earlier --json"
    )
    rt = bsub.add_parser("realtime", help="realtime episodes over the stack vs in process")
    rt.add_argument("--scenario", default=DEFAULT_SCENARIO)
    rt.add_argument(
        "--cases", default=None,
        help="comma list of cases, each CASE or CASE:OPTION=VALUE+... (e.g. reactive:stick=true;"
        " default: the scenario's default case)",
    )  # fmt: skip
    rt.add_argument("--runs", type=int, default=10, help="runs per case (seeds first-seed ...)")
    rt.add_argument("--first-seed", type=int, default=0)
    rt.add_argument(
        "--remote-bridge", action="store_true",
        help="the bridge in its own network namespace across a veth link (root)",
    )  # fmt: skip
    rt.add_argument(
        "--controller", default="", metavar="OPTIONS",
        help="more options of the stack's controller, one string (e.g. '--iterate state')",
    )  # fmt: skip
    rt.add_argument("--json", type=Path, help="write the rows here")
    so = bsub.add_parser("soak", help="realtime episodes back to back: losses, rates, memory")
    so.add_argument("--scenario", default=DEFAULT_SCENARIO)
    so.add_argument("--case", default=None, help="the scenario's case (default its default)")
    so.add_argument("--minutes", type=float, default=10.0)
    so.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    so.add_argument("--json", type=Path, help="write the report here")


def _faults(args: argparse.Namespace) -> int:
    from ..bench.faults import FAULTS, run_faults, write_markdown

    if args.from_json is not None:
        if args.markdown is None:
            raise UsageError("markdown", "--from-json needs --markdown")
        try:
            doc = json.loads(args.from_json.read_text())
        except (OSError, ValueError) as exc:
            raise UsageError("from-json", f"cannot read {args.from_json}: {exc}") from None
        write_markdown(args.markdown, doc)
        return 0
    scenario = known_scenario(args.scenario)
    if args.case is not None and args.case not in scenario.cases:
        raise UsageError("case", f"unknown case {args.case!r}; known: {', '.join(scenario.cases)}")
    faults = [f for f in args.faults.split(",") if f]
    for f in faults:
        if f not in FAULTS:
            raise UsageError("faults", f"unknown fault {f!r}; known: {', '.join(FAULTS)}")
    if args.seed < 0:
        raise UsageError("seed", "must be >= 0")
    if not args.inject_after >= 0:
        raise UsageError("inject-after", "must be >= 0 seconds")

    def progress(row: Any) -> None:
        verdict = "survived" if row.survived else "FAILED"
        print(
            f"{row.fault}: {verdict} (episode {'ok' if row.episode_success else 'failed'}, "
            f"hold {row.hold_ms} ms, recovery {row.recovery_s} s)",
            file=sys.stderr,
            flush=True,
        )

    doc = run_faults(
        scenario, faults=faults, case=args.case, seed=args.seed,
        inject_after=args.inject_after, progress=progress,
    )  # fmt: skip
    print(write_json(args.json, doc))
    if args.markdown is not None:
        write_markdown(args.markdown, doc)
    return 0 if doc["survived"] == doc["total"] else 1


def _soak(args: argparse.Namespace) -> int:
    from ..bench.soak import run_soak

    scenario = known_scenario(args.scenario)
    if args.case is not None and args.case not in scenario.cases:
        raise UsageError("case", f"unknown case {args.case!r}; known: {', '.join(scenario.cases)}")
    if not args.minutes > 0:
        raise UsageError("minutes", "must be > 0")
    if args.seed < 0:
        raise UsageError("seed", "must be >= 0")
    doc = run_soak(scenario, minutes=args.minutes, case=args.case, first_seed=args.seed)
    print(write_json(args.json, doc))
    return 0 if doc["ok"] else 1


def _realtime(args: argparse.Namespace) -> int:
    from ..bench.realtime import parse_case, run_realtime

    scenario = known_scenario(args.scenario)
    cases = [c for c in (args.cases or "").split(",") if c] or None
    for c in cases or ():
        parse_case(scenario, c)  # FieldError names the field
    if args.runs < 1:
        raise UsageError("runs", "must be >= 1")
    if args.first_seed < 0:
        raise UsageError("first-seed", "must be >= 0")
    doc = run_realtime(
        scenario, cases=cases, runs=args.runs, first_seed=args.first_seed,
        remote_bridge=args.remote_bridge, controller_args=shlex.split(args.controller),
    )  # fmt: skip
    print(write_json(args.json, doc))
    return 0


def cmd_live_bench(args: argparse.Namespace) -> int:
    """Run ``bench faults``, ``bench soak`` or ``bench realtime``."""
    run = {"faults": _faults, "soak": _soak, "realtime": _realtime}[args.bench]
    try:
        return run(args)
    except FieldError as exc:
        raise UsageError(exc.field, exc.reason) from None
