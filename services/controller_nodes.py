"""Factories of the controller-side services for ``m3p2i serve <name>``.

``NODE_FACTORIES[name](bus, settings, args)`` builds the service from an open
bus (which the service then owns and closes), the bus settings (robot and
service id) and the parsed node options that :func:`add_arguments` added::

    add_bus_arguments(parser); add_arguments("worker", parser)
    ns = parser.parse_args(argv)
    settings = settings_from_args(ns)
    bus = open_bus(settings)
    NODE_FACTORIES["worker"](bus, settings, ns).run_forever()

Options of ``m3p2i``: ``--scenario``, ``--threads`` (local rollout threads,
default all cores, 0 = remote only), ``--pool``, ``--remote/--no-remote``,
``--deadline`` (s, default 0.8 x control period), ``--pace realtime|lockstep``,
``--idle-command none|zero``, ``--seed``, ``--predict/--no-predict``
(realtime: plan from the State predicted at the time its command takes
effect; default: the scenario's, on for pick-place), ``--plan-sync`` (lockstep only).
Options of ``worker``: ``--pool``, ``--worker-id`` (default the ``--id``),
``--threads`` (default 1), ``--max-samples``.

Bad option values raise :class:`NodeOptionError` naming the option.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from ..scenarios.registry import UnknownScenarioError, get_scenario, scenario_names
from ..schemas.keys import validate_name
from .runtime.bus import Bus
from .runtime.config import BusSettings
from .runtime.service import Service

__all__ = ["NODE_FACTORIES", "NodeFactory", "NodeOptionError", "add_arguments"]

NodeFactory = Callable[[Bus, BusSettings, argparse.Namespace], Service]


class NodeOptionError(ValueError):
    """A node option has an invalid value; the message names the option."""


def _arg(args: argparse.Namespace, name: str, default: Any) -> Any:
    value = getattr(args, name, None)
    return default if value is None else value


def _check_name(option: str, value: str) -> str:
    try:
        return validate_name(value, option)
    except ValueError as exc:
        raise NodeOptionError(f"{option}: {exc}") from None


def _check_int(option: str, value: Any, minimum: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise NodeOptionError(f"{option} must be an integer >= {minimum}, got {value!r}")
    return value


def add_arguments(name: str, parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of node ``name`` (``m3p2i`` or ``worker``) to ``parser``."""
    if name not in NODE_FACTORIES:
        raise NodeOptionError(f"unknown node {name!r}; known: {', '.join(sorted(NODE_FACTORIES))}")
    group = parser.add_argument_group(name)
    if name == "m3p2i":
        group.add_argument("--scenario", help="scenario name (default push-pull)")
        group.add_argument(
            "--threads", type=int, help="local rollout threads (default all cores, 0 = none)"
        )
        group.add_argument("--pool", help="rollout worker pool name (default 'default')")
        group.add_argument(
            "--remote",
            action=argparse.BooleanOptionalAction,
            default=None,
            help="use the pool's remote workers (default on)",
        )
        group.add_argument(
            "--deadline", type=float, help="rollout deadline per iteration, s (0.8 x period)"
        )
        group.add_argument(
            "--pace",
            "--clock",
            dest="pace",
            choices=["realtime", "lockstep"],
            help="default realtime (env M3P2I_CLOCK, as the bridge's --clock)",
        )
        group.add_argument(
            "--idle-command",
            dest="idle_command",
            choices=["none", "zero"],
            help="command sent without a plan (default none)",
        )
        group.add_argument("--seed", type=int, help="sampler seed (default 0)")
        group.add_argument(
            "--predict",
            action=argparse.BooleanOptionalAction,
            default=None,
            help="realtime: plan from the State predicted at the time its command takes "
            "effect, the measured latency ahead (default: the scenario's; pick-place on, "
            "push-pull off)",
        )
        group.add_argument(
            "--scenario-config",
            dest="scenario_config",
            help="JSON object of overrides to the scenario's config, merged into its "
            'defaults, e.g. \'{"sampling": {"fine_samples": 40}}\' (the workers get it too)',
        )
        group.add_argument(
            "--plan-sync",
            dest="plan_sync",
            action="store_true",
            default=None,
            help="lockstep: wait for the plan of each State's observation (needs an AIP "
            "with --every-observation)",
        )
    else:
        group.add_argument("--pool", help="pool name (default 'default')")
        group.add_argument("--worker-id", dest="worker_id", help="worker id (default the --id)")
        group.add_argument("--threads", type=int, help="rollout threads (default 1)")
        group.add_argument(
            "--max-samples", dest="max_samples", type=int, help="largest batch (default 4096)"
        )
    return parser


def make_controller(bus: Bus, settings: BusSettings, args: argparse.Namespace) -> Service:
    """The ``m3p2i`` controller node from bus settings and parsed options."""
    from .m3p2i.node import ControllerNode, ControllerOptions

    scenario = _arg(args, "scenario", "push-pull")
    if scenario not in scenario_names():
        raise NodeOptionError(
            f"--scenario: unknown scenario {scenario!r}; known: {', '.join(scenario_names())}"
        )
    threads = _check_int("--threads", _arg(args, "threads", os.cpu_count() or 1), 0)
    deadline = _arg(args, "deadline", None)
    if deadline is not None and not (isinstance(deadline, int | float) and 0 < deadline < 60):
        raise NodeOptionError(
            f"--deadline must be a number of seconds in (0, 60), got {deadline!r}"
        )
    remote = bool(_arg(args, "remote", True))
    if threads == 0 and not remote:
        raise NodeOptionError("--threads 0 needs --remote (no rollout capacity otherwise)")
    pace = _arg(args, "pace", "realtime")
    idle = _arg(args, "idle_command", "none")
    seed = _check_int("--seed", _arg(args, "seed", 0), 0)
    plan_sync = bool(_arg(args, "plan_sync", False))
    if plan_sync and pace != "lockstep":
        raise NodeOptionError(f"--plan-sync needs --pace lockstep, got --pace {pace}")
    try:
        options = ControllerOptions(
            scenario=scenario,
            threads=threads,
            pool=_check_name("--pool", _arg(args, "pool", "default")),
            remote=remote,
            deadline_s=deadline,
            pace=pace,
            idle_command=idle,
            seed=seed,
            predict_latency=getattr(args, "predict", None),
            plan_sync=plan_sync,
        )
    except ValidationError as exc:
        raise NodeOptionError(f"m3p2i options: {exc}") from None
    try:
        bundle = configured_scenario(scenario, _arg(args, "scenario_config", None))
        return ControllerNode(
            bus,
            robot=settings.robot,
            service_id=settings.service_id,
            options=options,
            owns_bus=True,
            scenario=bundle,
        )
    except UnknownScenarioError as exc:
        raise NodeOptionError(f"--scenario: {exc}") from None


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def configured_scenario(name: str, overrides: str | None) -> Any:
    """Scenario ``name`` with the JSON object ``overrides`` merged into its default config
    (built as a worker builds it from a spec, ``build_scenario``); NodeOptionError naming
    ``--scenario-config`` (and the field) if it is not valid."""
    from .worker.node import RequestRejectedError, build_scenario

    if overrides is None:
        return get_scenario(name)
    try:
        over = json.loads(overrides)
    except json.JSONDecodeError as exc:
        raise NodeOptionError(f"--scenario-config: not JSON ({exc})") from None
    if not isinstance(over, dict):
        raise NodeOptionError("--scenario-config: expected a JSON object")
    config = _merge(get_scenario(name).cfg.model_dump(), over)
    try:
        return build_scenario({"name": name, "config": config})
    except RequestRejectedError as exc:
        msg = str(exc).removeprefix("scenario spec: ")
        raise NodeOptionError(f"--scenario-config: {msg}") from None


def make_worker(bus: Bus, settings: BusSettings, args: argparse.Namespace) -> Service:
    """The ``worker`` rollout node from bus settings and parsed options."""
    from .worker.node import WorkerNode

    pool = _check_name("--pool", _arg(args, "pool", "default"))
    service_id = settings.service_id
    if service_id == "0" and getattr(args, "worker_id", None) is None:
        # unnamed workers (docker-compose --scale worker=N) must not share one key
        host = re.sub(r"[^A-Za-z0-9_.-]", "-", socket.gethostname())[:40] or "host"
        service_id = f"{host}-{os.getpid()}"
    worker_id = _check_name("--worker-id", _arg(args, "worker_id", service_id))
    threads = _check_int("--threads", _arg(args, "threads", 1), 1)
    max_samples = _check_int("--max-samples", _arg(args, "max_samples", 4096), 1)
    return WorkerNode(
        bus,
        robot=settings.robot,
        service_id=service_id,
        pool=pool,
        worker_id=worker_id,
        threads=threads,
        max_samples=max_samples,
        owns_bus=True,
    )


NODE_FACTORIES: dict[str, NodeFactory] = {"m3p2i": make_controller, "worker": make_worker}
