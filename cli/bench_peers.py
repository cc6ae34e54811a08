"""``m3p2i bench speed`` (our controller, its limit and its peers) and
``m3p2i bench peers-quality`` (pytorch-mppi against ours in episodes)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..scenarios.registry import DEFAULT_SCENARIO
from .errors import UsageError
from .output import write_json
from .scenario_args import known_scenario

__all__ = ["add_peer_bench_args", "cmd_peers_quality", "cmd_speed"]

#: pytorch-mppi's temperature in both benchmarks (tuning-log.md, "Peers").
DEFAULT_LAMBDA = 1.0


def add_peer_bench_args(bsub: Any, speed: argparse.ArgumentParser) -> None:
    """The peers' options of ``speed`` and the ``peers-quality`` subparser of ``bsub``."""
    from ..bench.peers import PEERS

    speed.add_argument(
        "--peers", default=",".join(PEERS),
        help=f"comma list measured beside ours (default {','.join(PEERS)}; 'none' for none)",
    )  # fmt: skip
    speed.add_argument(
        "--loop-iterations", type=int, default=20,
        help="python-loop iterations, spread over the run (default 20)",
    )  # fmt: skip
    speed.add_argument("--lambda", dest="torch_lambda", type=float, default=DEFAULT_LAMBDA,
                       help=f"pytorch-mppi's temperature (default {DEFAULT_LAMBDA:g})")  # fmt: skip
    pq = bsub.add_parser(
        "peers-quality", help="pytorch-mppi against ours at equal samples per second, episodes"
    )
    pq.add_argument("--scenario", default=DEFAULT_SCENARIO)
    pq.add_argument("--case", default=None, help="the scenario's case (default its default)")
    pq.add_argument("--skill", default="push", help="the fixed plan pytorch-mppi optimises")
    pq.add_argument("--trials", type=int, default=10)
    pq.add_argument("--first-seed", type=int, default=0)
    pq.add_argument("--timeout", type=float, default=None, help="sim seconds per trial")
    pq.add_argument("--threads", type=int, default=None)
    pq.add_argument("--lambda", dest="torch_lambda", type=float, default=DEFAULT_LAMBDA,
                    help=f"pytorch-mppi's temperature (default {DEFAULT_LAMBDA:g})")  # fmt: skip
    pq.add_argument("--json", type=Path)


def _check_lambda(value: float) -> None:
    if not value > 0:
        raise UsageError("lambda", "must be > 0")


def cmd_speed(args: argparse.Namespace) -> int:
    from ..bench.peers import PEERS
    from ..bench.speed import run_speed

    if args.iterations < 1:
        raise UsageError("iterations", "must be >= 1")
    if args.loop_iterations < 1:
        raise UsageError("loop-iterations", "must be >= 1")
    _check_lambda(args.torch_lambda)
    peers = tuple(p for p in args.peers.split(",") if p and p != "none")
    for p in peers:
        if p not in PEERS:
            raise UsageError("peers", f"unknown peer {p!r}; known: {', '.join(PEERS)}")
    doc = run_speed(
        known_scenario(args.scenario), args.iterations, args.threads, peers=peers,
        loop_iterations=args.loop_iterations, torch_lambda=args.torch_lambda,
    )  # fmt: skip
    print(write_json(args.json, doc))
    return 0


def cmd_peers_quality(args: argparse.Namespace) -> int:
    from ..bench.peers import torch_missing
    from ..bench.peers_quality import run_peers_quality

    scenario = known_scenario(args.scenario)
    case = args.case or scenario.default_case
    if case not in scenario.cases:
        raise UsageError("case", f"unknown case {case!r}; known: {', '.join(scenario.cases)}")
    if args.skill not in scenario.fixed_plans:
        known = ", ".join(scenario.fixed_plans)
        raise UsageError("skill", f"unknown skill {args.skill!r}; known: {known}")
    if args.trials < 1:
        raise UsageError("trials", "must be >= 1")
    if args.first_seed < 0:
        raise UsageError("first-seed", "must be >= 0")
    _check_lambda(args.torch_lambda)
    missing = torch_missing()
    if missing is not None:
        raise UsageError("peers-quality", missing)
    doc = run_peers_quality(
        scenario, args.trials, case=case, skill=args.skill, first_seed=args.first_seed,
        timeout=args.timeout, nthread=args.threads, torch_lambda=args.torch_lambda,
    )  # fmt: skip
    print(write_json(args.json, doc))
    return 0
