"""``m3p2i serve <service>``: run one service of the stack as this process.

Services: router (a Zenoh router in-process), bridge, observer, aip,
disturbance (services/nodes.py), m3p2i and worker
(services/controller_nodes.py). Every service takes the shared bus flags
(--config --mode --connect --listen --robot --id ...; env M3P2I_*) and its
own options; bad values stop it at start with a message naming the option.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from .errors import UsageError

SERVICES = ("router", "bridge", "observer", "aip", "m3p2i", "worker", "disturbance")


def _parser(name: str) -> argparse.ArgumentParser:
    from ..services.runtime import add_bus_arguments

    p = argparse.ArgumentParser(prog=f"m3p2i serve {name}", description=f"run the {name} service")
    add_bus_arguments(p)
    p.add_argument("--log-level", default="INFO")
    if name in ("m3p2i", "worker"):
        from ..services import controller_nodes

        controller_nodes.add_arguments(name, p)
    elif name != "router":
        from ..services import nodes

        nodes.add_node_arguments(name, p)
    return p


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
