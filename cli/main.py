"""The ``m3p2i`` command line.

Bad input (unknown names, impossible positions, invalid config values) ends
with one line naming the field and exit code 2, never a traceback. Commands
that take a scenario (``run``, ``up``, ``bench table``) add that scenario's
own options: ``m3p2i run push-pull --help`` lists push-pull's.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from pydantic import ValidationError

from ..core.scenario import Scenario
from ..scenarios.addons import table_of
from ..scenarios.registry import (
    DEFAULT_SCENARIO,
    PAPER_TABLES,
    ScenarioLoadError,
    scenario_names,
)
from .bench_live import LIVE_BENCHES
from .errors import UsageError
from .flags import join_negative_values
from .introspect import COMMANDS as INTROSPECT_COMMANDS
from .introspect import cmd_introspect
from .output import write_json
from .scenario_args import ScenarioFlags, add_scenario_flags, configured, known_scenario


def _scenario_at(argv: Sequence[str], index: int) -> Scenario | None:
    """The scenario named at ``argv[index]`` if it is a registered one."""
    if len(argv) > index and not argv[index].startswith("-") and argv[index] in scenario_names():
        return known_scenario(argv[index])
    return None


def _add_table(p: argparse.ArgumentParser, scenario: Scenario | None) -> ScenarioFlags | None:
    table = table_of(scenario) if scenario is not None else None
    p.add_argument("--trials", type=int, default=table.trials if table else 20)
    p.add_argument("--out", type=Path, default=None, help="results directory")
    cases = ",".join(table.default_cases) if table else ""
    p.add_argument("--cases", default=cases, help=f"comma list (default {cases or 'all'})")
    methods = ",".join(table.default_methods) if table else "aip"
    p.add_argument("--skills", default=methods, help=f"comma list of methods (default {methods})")
    p.add_argument("--timeout", type=float, default=None, help="sim seconds per trial")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--first-seed", type=int, default=0, help="seed of the first trial")
    p.add_argument("--transport", default=None, help="inprocess|zenoh (lock-step over the stack)")
    p.add_argument(
        "--plots",
        type=Path,
        default=None,
        metavar="DIR",
        help="also draw the table beside the paper's as PNG figures into DIR",
    )
    if scenario is None:
        return None
    return add_scenario_flags(p, scenario)


def _parser(argv: Sequence[str]) -> tuple[argparse.ArgumentParser, ScenarioFlags | None]:
    """The parser for ``argv`` (with the named scenario's options where a command takes one)."""
    from .acl import add_acl_args
    from .bench_fuzz import add_fuzz_bench_args
    from .bench_live import add_live_bench_args
    from .bench_peers import add_peer_bench_args
    from .estop import add_estop_args
    from .export import add_export_args
    from .health import add_health_args
    from .introspect import add_introspect_commands
    from .record import add_record_commands
    from .remote import add_remote_args
    from .run import add_run_args
    from .up_options import add_up_args

    p = argparse.ArgumentParser(
        prog="m3p2i", description="Active Inference + Multi-Modal MPPI on MuJoCo"
    )
    p.add_argument("--log-level", default="WARNING")
    sub = p.add_subparsers(dest="command", required=True)
    command = argv[0] if argv else ""
    flags: ScenarioFlags | None = None

    run = sub.add_parser("run", help="run one closed-loop episode in simulated time")
    run_flags = add_run_args(run, _scenario_at(argv, 1) if command == "run" else None)
    up = sub.add_parser("up", help="the whole stack as local processes with an embedded router")
    up_flags = add_up_args(up, _scenario_at(argv, 1) if command == "up" else None)
    flags = run_flags if command == "run" else up_flags if command == "up" else None

    bench = sub.add_parser("bench", help="benchmarks")
    bsub = bench.add_subparsers(dest="bench", required=True)
    which = argv[1] if command == "bench" and len(argv) > 1 else ""
    for name, scen in PAPER_TABLES.items():
        tp = bsub.add_parser(name, help=f"the paper's Table {'I' * int(name[-1])} ({scen})")
        tflags = _add_table(tp, known_scenario(scen) if which == name else None)
        if which == name:
            flags = tflags
    tg = bsub.add_parser("table", help="a scenario's results table")
    tg.add_argument("scenario")
    tflags = _add_table(tg, _scenario_at(argv, 2) if which == "table" else None)
    if which == "table":
        flags = tflags
    sp = bsub.add_parser("speed", help="controller rate against the physical limit")
    sp.add_argument("--scenario", default=DEFAULT_SCENARIO, help="|".join(scenario_names()))
    sp.add_argument("--json", type=Path)
    sp.add_argument("--iterations", type=int, default=100)
    sp.add_argument("--threads", type=int, default=None)
    add_peer_bench_args(bsub, sp)  # speed's peers, peers-quality
    tr = bsub.add_parser("transport", help="hop latencies and stack rate over Zenoh on loopback")
    tr.add_argument("--json", type=Path)
    tr.add_argument("--count", type=int, default=500, help="messages per type")
    tr.add_argument(
        "--repeats", type=int, default=3, help="stack / in-process episode pairs for the rate"
    )
    add_live_bench_args(bsub)  # faults, soak
    add_fuzz_bench_args(bsub)  # fuzz
    po = bsub.add_parser("pool", help="rollout throughput through 1 and N worker processes")
    po.add_argument("--workers", type=int, default=2)
    po.add_argument("--seconds", type=float, default=3.0)
    po.add_argument("--json", type=Path)

    plan = sub.add_parser("plan", help="the AIP's answer to a symbolic observation, as JSON")
    plan.add_argument("scenario")
    plan.add_argument("--obs", action="append", default=[], metavar="KEY=VALUE")

    serve = sub.add_parser("serve", help="run one service of the stack", add_help=False)
    serve.add_argument("service", help="router|bridge|observer|aip|m3p2i|worker|disturbance")
    serve.add_argument("rest", nargs=argparse.REMAINDER)

    add_introspect_commands(sub)  # echo, hz, status, get, set
    add_record_commands(sub)  # record, replay
    q = sub.add_parser("query", help="print the planner's or controller's state as JSON")
    q.add_argument("target", help="planner|controller")
    add_remote_args(q)
    add_health_args(sub.add_parser("health", help="exit 0 if a service of a stack is alive"))
    add_estop_args(sub.add_parser("estop", help="engage (or --clear) a bridge's emergency stop"))
    add_acl_args(sub.add_parser("acl", help="write a router's access control for a robot's stack"))
    export_flags = add_export_args(
        sub, _scenario_at(argv, 2) if command == "export" and argv[1:2] == ["world"] else None
    )
    if command == "export":
        flags = export_flags

    sch = sub.add_parser("schemas", help="wire-contract tools")
    ssub = sch.add_subparsers(dest="schemas", required=True)
    ex = ssub.add_parser("export", help="write JSON Schema for every message")
    ex.add_argument("dir", type=Path)
    return p, flags


def _csv(text: str) -> tuple[str, ...]:
    return tuple(c for c in text.split(",") if c)


def _cmd_table(args: argparse.Namespace, flags: ScenarioFlags | None) -> int:
    from ..bench.table import TRANSPORTS, run_table
    from ..services.plan_sources import plan_methods

    name = PAPER_TABLES.get(args.bench) or args.scenario
    if flags is None:
        known_scenario(name)
        raise UsageError("scenario", f"cannot read the options of {name!r}")
    scenario = configured(
        flags.scenario, flags.observer_overrides(args), observer_flags=flags.observer
    )
    if args.trials < 1:
        raise UsageError("trials", "must be >= 1")
    if args.first_seed < 0:
        raise UsageError("first-seed", "must be >= 0")
    cases, methods = _csv(args.cases), _csv(args.skills)
    for c in cases:
        if c not in scenario.cases:
            raise UsageError("cases", f"unknown case {c!r}; known: {', '.join(scenario.cases)}")
    known = plan_methods(scenario)
    for m in methods:
        if m not in known:
            raise UsageError("skills", f"unknown skill {m!r}; known: {', '.join(known)}")
    transport = args.transport or ("zenoh" if args.bench == "table1" else "inprocess")
    if transport not in TRANSPORTS:
        raise UsageError(
            "transport", f"unknown transport {transport!r}; known: {', '.join(TRANSPORTS)}"
        )
    out = args.out or Path("results") / (args.bench if args.bench != "table" else name)
    rows = run_table(
        scenario, args.trials, out, cases=cases, methods=methods, timeout=args.timeout,
        nthread=args.threads, transport=transport, first_seed=args.first_seed,
        options=flags.episode_options(args),
    )  # fmt: skip
    print((out / "results.md").read_text())
    if args.plots is not None:
        from ..bench.plots import plots_from_results

        name = args.bench if args.bench != "table" else name
        for path in plots_from_results(table_of(scenario), out, args.plots, name):
            print(f"plot: {path}")
    return 0 if rows else 1


def _cmd_bench(args: argparse.Namespace, flags: ScenarioFlags | None) -> int:
    if args.bench in (*PAPER_TABLES, "table"):
        return _cmd_table(args, flags)
    if args.bench == "fuzz":
        from .bench_fuzz import cmd_fuzz

        return cmd_fuzz(args)
    if args.bench in LIVE_BENCHES:
        from .bench_live import cmd_live_bench

        return cmd_live_bench(args)
    if args.bench == "pool":
        from ..bench.pool import measure_pool_throughput

        if args.workers < 2:
            raise UsageError("workers", "must be >= 2 (it is compared with 1 worker)")
        if not args.seconds > 0:
            raise UsageError("seconds", "must be > 0")
        return _emit(measure_pool_throughput(args.workers, args.seconds), args.json)
    if args.bench == "transport":
        from ..bench.transport import run_transport

        if args.count < 10:
            raise UsageError("count", "must be >= 10")
        if args.repeats < 1:
            raise UsageError("repeats", "must be >= 1")
        return _emit(run_transport(args.count, args.repeats), args.json)
    from .bench_peers import cmd_peers_quality, cmd_speed

    if args.bench == "peers-quality":
        return cmd_peers_quality(args)
    return cmd_speed(args)


def _emit(doc: dict[str, object], path: Path | None) -> int:
    """Print a benchmark's JSON document and write it to ``path`` if given."""
    print(write_json(path, doc))
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from ..core.aip import inspect_plan

    scenario = known_scenario(args.scenario)
    obs: dict[str, object] = {}
    for item in args.obs:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError("obs", f"expected KEY=VALUE, got {item!r}")
        obs[key] = value
    report = inspect_plan(scenario.task(), obs)
    print(json.dumps(report, indent=2))
    return 2 if report.get("status") == "rejected" else 0


def _cmd_schemas(args: argparse.Namespace) -> int:
    from ..schemas.export import export_json_schemas

    for path in export_json_schemas(args.dir):
        print(path)
    return 0


def _check_environment() -> None:
    """Stop at start, naming the field, on a bad ``M3P2I_*`` value or settings file: every
    command but ``plan`` and ``schemas`` opens a bus or starts services that read them."""
    from ..services.runtime.config import ConfigError, check_environment

    try:
        check_environment()
    except ConfigError as err:
        raise UsageError("config", str(err)) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    argv = join_negative_values(list(sys.argv[1:] if argv is None else argv))
    try:
        parser, flags = _parser(argv)
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # argparse's own error (or --help): its message is out
            return int(exc.code or 0) if not isinstance(exc.code, str) else 2
        logging.basicConfig(
            level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
        )
        if args.command not in ("plan", "schemas"):
            _check_environment()
        if args.command == "run":
            from .run import cmd_run

            return cmd_run(args, flags)
        if args.command == "bench":
            return _cmd_bench(args, flags)
        if args.command == "plan":
            return _cmd_plan(args)
        if args.command == "serve":
            from .serve import cmd_serve

            return cmd_serve(args.service, args.rest)
        if args.command == "up":
            from .stack import cmd_up
            from .up_options import up_options

            return cmd_up(up_options(args, flags))
        if args.command in INTROSPECT_COMMANDS:
            return cmd_introspect(args)
        if args.command == "record":
            from .record import cmd_record

            return cmd_record(args)
        if args.command == "replay":
            from .record import cmd_replay

            return cmd_replay(args)
        if args.command == "query":
            from .remote import cmd_query

            return cmd_query(args)
        if args.command == "acl":
            from .acl import cmd_acl

            return cmd_acl(args, argv[1:])
        if args.command == "health":
            from .health import cmd_health

            return cmd_health(args)
        if args.command == "estop":
            from .estop import cmd_estop

            return cmd_estop(args)
        if args.command == "export":
            from .export import cmd_export

            return cmd_export(args, flags)
        return _cmd_schemas(args)
    except UsageError as err:
        print(f"m3p2i: error: {err}", file=sys.stderr)
        return 2
    except ScenarioLoadError as err:
        print(f"m3p2i: error: scenario: {err}", file=sys.stderr)
        return 2
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(x) for x in first["loc"]) or "config"
        print(f"m3p2i: error: {field}: {first['msg']}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entry()
