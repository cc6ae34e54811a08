"""``m3p2i serve <service>``: run one service of the stack as this process.

Services: router (a Zenoh router in-process), bridge, observer, aip,
disturbance (services/nodes.py), m3p2i and worker
(services/controller_nodes.py). Every service takes the shared bus flags
(--config --mode --connect --listen --robot --id ...; env M3P2I_*) and its
own options, each also settable as ``M3P2I_<OPTION>`` (``--clock`` is
M3P2I_CLOCK, ``--pool`` M3P2I_POOL, ...), which is how the containers of
docker-compose.yml are configured; bad values stop it at start with a
message naming the option.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping, Sequence

from ..services.runtime.config import ENV_PREFIX
from .errors import UsageError

SERVICES = ("router", "bridge", "observer", "aip", "m3p2i", "worker", "disturbance")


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
        if isinstance(action, argparse.BooleanOptionalAction):
            value: object = raw.strip().lower() in ("1", "true", "yes", "on")
        elif action.nargs == 0:
            value = raw.strip().lower() in ("1", "true", "yes", "on")
        else:
            try:
                value = action.type(raw) if callable(action.type) else raw
            except (TypeError, ValueError):
                raise UsageError(var, f"invalid value {raw!r} for {long[0]}") from None
            if action.choices is not None and value not in action.choices:
                choices = ", ".join(map(str, action.choices))
                raise UsageError(var, f"{raw!r} is not one of {choices}")
        action.default = value


def _parser(name: str, env: Mapping[str, str] | None = None) -> argparse.ArgumentParser:
    from ..services.runtime import add_bus_arguments

    p = argparse.ArgumentParser(prog=f"m3p2i serve {name}", description=f"run the {name} service")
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
    if name in ("m3p2i", "worker"):
        from ..services import controller_nodes

        controller_nodes.add_arguments(name, p)
    elif name != "router":
        from ..services import nodes

        nodes.add_node_arguments(name, p)
    _env_defaults(p, first, os.environ if env is None else env)
    return p


def _lower_priority(nice: int) -> None:
    """Raise this process's niceness by ``nice`` (every thread started later inherits it).

    Called before the bus opens, so that Zenoh's and the bus's threads run at
    the lower priority too.
    """
    if not 0 <= nice <= 19:
        raise UsageError("nice", f"must be in 0..19, got {nice}")
    if nice:
        os.nice(nice)


def cmd_serve(name: str, argv: Sequence[str]) -> int:
    """Parse the service's own arguments and run it until SIGINT/SIGTERM."""
    if name not in SERVICES:
        raise UsageError("service", f"unknown service {name!r}; known: {', '.join(SERVICES)}")
    if name == "router":
        from ..services.runtime import router

        return router.main(list(argv))
    from ..services.runtime import ConfigError, configure_logging, open_bus, settings_from_args

    args = _parser(name).parse_args(list(argv))
    configure_logging(args.log_level.upper())
    _lower_priority(args.nice)
    try:
        settings = settings_from_args(args)
    except ConfigError as err:
        raise UsageError("config", str(err)) from None
    if name in ("m3p2i", "worker"):
        from ..services import controller_nodes

        factory = controller_nodes.NODE_FACTORIES[name]
        option_error: type[Exception] = controller_nodes.NodeOptionError
    else:
        from ..services import nodes

        try:
            nodes.validate_node_args(name, args)
        except nodes.NodeOptionError as err:
            raise UsageError("option", str(err)) from None
        factory = nodes.NODE_FACTORIES[name]
        option_error = nodes.NodeOptionError
    bus = open_bus(settings)
    try:
        node = factory(bus, settings, args)
    except option_error as err:
        bus.close()
        raise UsageError("option", str(err)) from None
    except Exception:
        bus.close()
        raise
    return node.run_forever()
