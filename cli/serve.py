"""``m3p2i serve <service>``: run one service of the stack as this process.

Services: the router (a Zenoh router in-process) and every node of the
manifest (``services/manifest.py``: bridge, observer, aip, m3p2i, worker,
disturbance). Every service takes the shared bus flags (--config --mode
--connect --listen --robot --id ...; env M3P2I_*) and its own options, each
also settable as ``M3P2I_<OPTION>`` (``--clock`` is M3P2I_CLOCK, ``--pool``
M3P2I_POOL, ...), which is how the containers of docker-compose.yml are
configured. A service that runs a scenario also takes that scenario's flags
(``m3p2i serve bridge --scenario pick-place --help`` lists them). Bad values
stop it at start with one line naming the option and exit code 2.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping, Sequence

from ..core.scenario import FieldError
from ..scenarios.registry import DEFAULT_SCENARIO
from ..services.manifest import ROUTER, Inputs, NodeSpec, node_spec, service_names
from ..services.runtime.config import ENV_PREFIX
from .errors import UsageError
from .flags import add_model_flags, flag_of, model_from_flags
from .scenario_args import ScenarioFlags, add_scenario_flags, configured, known_scenario

__all__ = ["cmd_serve", "node_inputs", "serve_parser"]


def _env_defaults(parser: argparse.ArgumentParser, first: int, env: Mapping[str, str]) -> None:
    """Let ``M3P2I_<OPTION>`` set the default of each service option (flags still win).

    Only the options added after the bus flags (index ``first`` on): the bus
    settings read their own environment (services/runtime/config.py). A
    value from the environment is parsed and checked like the flag.
    """
    for action in parser._actions[first:]:
        long = [o for o in action.option_strings if o.startswith("--")]
        if not long or action.dest == "help":
            continue
        names = [ENV_PREFIX + o[2:].replace("-", "_").upper() for o in long]
        found = [v for v in names if v in env]
        if not found:
            continue
        var = found[0]
        raw = env[var]
        if isinstance(action, argparse.BooleanOptionalAction) or action.nargs == 0:
            value: object = raw.strip().lower() in ("1", "true", "yes", "on")
        else:
            try:
                value = action.type(raw) if callable(action.type) else raw
            except (TypeError, ValueError):
                raise UsageError(var, f"invalid value {raw!r} for {long[0]}") from None
            if action.choices is not None and value not in action.choices:
                choices = ", ".join(map(str, action.choices))
                raise UsageError(var, f"{raw!r} is not one of {choices}")
        action.default = value


def _scenario_name(argv: Sequence[str], env: Mapping[str, str]) -> str:
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--scenario")
    ns, _ = pre.parse_known_args(list(argv))
    return str(ns.scenario or env.get(ENV_PREFIX + "SCENARIO") or DEFAULT_SCENARIO)


def serve_parser(
    spec: NodeSpec, argv: Sequence[str], env: Mapping[str, str]
) -> tuple[argparse.ArgumentParser, list[str], ScenarioFlags | None]:
    """The parser of ``serve <spec.name>``: bus flags, the node's options and, for a node
    that runs a scenario, that scenario's flags; with the option fields and those flags."""
    from ..services.runtime import add_bus_arguments

    p = argparse.ArgumentParser(
        prog=f"m3p2i serve {spec.name}", description=f"run the {spec.name} service: "
        f"{spec.summary}"
    )  # fmt: skip
    add_bus_arguments(p)
    p.add_argument("--log-level", default="INFO")
    p.add_argument(
        "--nice",
        type=int,
        default=0,
        help="lower this process's CPU priority by N (0-19) before the bus opens; "
        "for services off the control path, so that bridge and controller come first "
        "on a loaded machine",
    )
    first = len(p._actions)
    fields = add_model_flags(p, spec.options, title=spec.name)
    flags: ScenarioFlags | None = None
    if "scenario" in spec.options.model_fields:
        scenario = known_scenario(_scenario_name(argv, env))
        flags = add_scenario_flags(
            p,
            scenario,
            episode=spec.scenario_flags == "episode",
            observer=spec.scenario_flags == "observer",
        )
    _env_defaults(p, first, env)
    return p, fields, flags


def node_inputs(
    spec: NodeSpec, ns: argparse.Namespace, fields: Sequence[str], flags: ScenarioFlags | None
) -> Inputs:
    """The node's options, its configured scenario and episode defaults; checked, before
    any bus is opened (:class:`UsageError` names the option)."""
    options = model_from_flags(spec.options, ns, fields)
    scenario = None
    episode: dict[str, object] = {}
    if flags is not None:
        overrides = flags.observer_overrides(ns)
        config_json = getattr(options, "scenario_config", None)
        scenario = configured(flags.scenario, overrides, config_json, observer_flags=flags.observer)
        episode = dict(flags.episode_options(ns))
    inputs = Inputs(options, scenario, episode)  # type: ignore[arg-type]
    if spec.check is not None:
        try:
            spec.check(inputs)
        except FieldError as exc:
            raise UsageError(flag_of(exc.field), exc.reason) from None
    return inputs


def _lower_priority(nice: int) -> None:
    """Raise this process's niceness to at least ``nice`` (every thread started later
    inherits it); a process started niced already (``nice -n``, as ``m3p2i up`` starts
    the services off the control path) keeps its niceness if it is as low.

    Called before the bus opens, so that Zenoh's and the bus's threads run at
    the lower priority too.
    """
    if not 0 <= nice <= 19:
        raise UsageError("nice", f"must be in 0..19, got {nice}")
    current = os.nice(0)
    if nice > current:
        os.nice(nice - current)


def cmd_serve(name: str, argv: Sequence[str]) -> int:
    """Parse the service's own arguments and run it until SIGINT/SIGTERM."""
    if name not in service_names():
        raise UsageError(
            "service", f"unknown service {name!r}; known: {', '.join(service_names())}"
        )
    if name == ROUTER:
        from ..services.runtime import router

        return router.main(list(argv))
    from ..services.runtime import ConfigError, configure_logging, open_bus, settings_from_args

    spec = node_spec(name)
    parser, fields, flags = serve_parser(spec, argv, os.environ)
    args = parser.parse_args(list(argv))
    configure_logging(args.log_level.upper())
    _lower_priority(args.nice)
    try:
        settings = settings_from_args(args)
    except ConfigError as err:
        raise UsageError("config", str(err)) from None
    inputs = node_inputs(spec, args, fields, flags)
    bus = open_bus(settings)
    try:
        node = spec.build(bus, settings, inputs)
    except Exception:
        bus.close()
        raise
    return node.run_forever()
