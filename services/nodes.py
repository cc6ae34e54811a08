"""Node factories for ``m3p2i serve <name>``: CLI options, validation, construction.

For each node name (``bridge``, ``observer``, ``aip``, ``disturbance``)
:data:`NODE_ARGUMENTS` adds the node's options to an ``argparse`` parser and
:data:`NODE_FACTORIES` builds the node from a bus, the bus settings (robot,
service id) and the parsed options::

    add_bus_arguments(parser); NODE_ARGUMENTS[name](parser)
    ns = parser.parse_args()
    options = validate_node_args(name, ns)      # optional: fail before opening the bus
    settings = settings_from_args(ns)
    bus = open_bus(settings)
    node = NODE_FACTORIES[name](bus, settings, ns)   # the node owns (closes) the bus
    node.run_forever()

Bad option values raise :class:`NodeOptionError` naming the option, e.g.
``--command-timeout: Input should be greater than 0``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from ..schemas.messages import ResetRequest
from .aip.node import PLAN_INTERFACES, AipConfig, AipNode
from .bridge.base import BridgeError, RobotBridge
from .bridge.node import AutoStart, BridgeConfig, BridgeNode
from .bridge.sim import SimBridge
from .bridge.sim_pick_place import PickPlaceSimBridge
from .disturbance.node import SCHEDULERS, DisturbanceNode
from .disturbance.script import DisturbanceScript, ScriptError
from .observer.core import STATE_OBSERVERS, ObserverConfig
from .observer.node import ObserverNode
from .runtime.bus import Bus
from .runtime.config import BusSettings
from .runtime.service import Service

__all__ = [
    "NODE_ARGUMENTS",
    "NODE_FACTORIES",
    "NodeFactory",
    "NodeOptionError",
    "add_aip_arguments",
    "add_bridge_arguments",
    "add_disturbance_arguments",
    "add_node_arguments",
    "add_observer_arguments",
    "check_stick",
    "validate_node_args",
]

C = TypeVar("C", bound=BaseModel)
NodeFactory = Callable[[Bus, BusSettings, argparse.Namespace], Service]

#: Bridge scenarios with a simulated robot.
SIM_BRIDGES: dict[str, Callable[[], RobotBridge]] = {
    "push-pull": SimBridge,
    "pick-place": PickPlaceSimBridge,
}


class NodeOptionError(ValueError):
    """A node option has a bad value; the message starts with the option, e.g. ``--delta``."""


def _options(model: type[C], ns: argparse.Namespace, flags: Mapping[str, str], **extra: Any) -> C:
    """Build ``model`` from the namespace attributes named in ``flags`` (None = default)."""
    values = {field: getattr(ns, field) for field in flags if getattr(ns, field, None) is not None}
    values.update(extra)
    try:
        return model(**values)
    except ValidationError as exc:
        parts = []
        for err in exc.errors():
            field = str(err["loc"][0]) if err["loc"] else ""
            flag = flags.get(field, f"--{field.replace('_', '-')}")
            parts.append(f"{flag}: {err['msg']}")
        raise NodeOptionError("; ".join(parts)) from None


def _choice(name: str, value: str, known: Mapping[str, object]) -> str:
    if value not in known:
        raise NodeOptionError(
            f"{name}: unknown scenario {value!r}; known: {', '.join(sorted(known))}"
        )
    return value


# -- bridge ---------------------------------------------------------------------------
_BRIDGE_FLAGS = {
    "clock": "--clock",
    "state_rate": "--state-rate",
    "command_timeout": "--command-timeout",
    "control_period": "--control-period",
    "lockstep_wait": "--lockstep-wait",
    "lockstep_on_timeout": "--lockstep-on-timeout",
}


def add_bridge_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--scenario --clock --state-rate --command-timeout --control-period
    --lockstep-wait --lockstep-on-timeout --autostart --stick``."""
    g = parser.add_argument_group("bridge")
    g.add_argument(
        "--scenario", default="push-pull", help="simulated scenario (push-pull|pick-place)"
    )
    g.add_argument(
        "--clock",
        choices=["realtime", "lockstep"],
        help="realtime: paced to wall time; lockstep: one control period per command "
        "(default realtime)",
    )
    g.add_argument("--state-rate", type=float, help="realtime State rate, Hz (default 100)")
    g.add_argument(
        "--command-timeout",
        type=float,
        help="realtime: hold the robot when the newest command is older, s (default 0.2)",
    )
    g.add_argument(
        "--control-period", type=float, help="lockstep: sim time per command, s (default 0.04)"
    )
    g.add_argument(
        "--lockstep-wait",
        type=float,
        help="lockstep: wall time to wait for a command before --lockstep-on-timeout, s "
        "(default 2)",
    )
    g.add_argument(
        "--lockstep-on-timeout",
        choices=["republish", "hold-step"],
        help="lockstep without a command: republish the same State (default) or hold the "
        "robot and step one period",
    )
    g.add_argument(
        "--autostart",
        metavar="CASE,SEED",
        help="reset to benchmark CASE with SEED at start (e.g. middle-corner,0 or "
        "vanilla,2); without "
        "it the bridge publishes nothing until a bridge/reset query",
    )
    g.add_argument(
        "--stick",
        action="store_true",
        default=None,
        help="pick-place: every episode moves the stick across the table once",
    )
    return parser


def _autostart(value: str | None) -> AutoStart | None:
    if value is None:
        return None
    case, _, seed = value.partition(",")
    try:
        return AutoStart(case=case.strip(), seed=int(seed) if seed.strip() else 0)
    except (ValueError, ValidationError):
        raise NodeOptionError(
            f"--autostart: expected CASE,SEED with SEED >= 0 (e.g. middle-corner,0), got {value!r}"
        ) from None


def _bridge_config(ns: argparse.Namespace) -> BridgeConfig:
    scenario = _choice("--scenario", getattr(ns, "scenario", None) or "push-pull", SIM_BRIDGES)
    check_stick(scenario, bool(getattr(ns, "stick", None)))
    auto = _autostart(getattr(ns, "autostart", None))
    config = _options(BridgeConfig, ns, _BRIDGE_FLAGS, autostart=auto)
    if auto is not None:
        bridge = _sim_bridge(scenario, ns)
        request = ResetRequest(scenario=bridge.scenario, case=auto.case, seed=auto.seed)
        try:
            bridge.check_reset(request)
        except BridgeError as exc:
            raise NodeOptionError(f"--autostart: {exc}") from None
    return config


def check_stick(scenario: str, stick: bool) -> None:
    """``--stick``: NodeOptionError naming it unless ``scenario`` has a stick (pick-place)."""
    if stick and scenario != "pick-place":
        raise NodeOptionError(f"--stick: only pick-place has a stick, not {scenario}")


def _sim_bridge(scenario: str, ns: argparse.Namespace) -> RobotBridge:
    """The simulated robot of ``scenario`` with its options (``--stick``)."""
    if scenario == "pick-place":
        return PickPlaceSimBridge(stick_moving=bool(getattr(ns, "stick", None)))
    return SIM_BRIDGES[scenario]()


def make_bridge(bus: Bus, settings: BusSettings, ns: argparse.Namespace) -> BridgeNode:
    """A :class:`BridgeNode` over a simulated robot of ``--scenario``."""
    config = _bridge_config(ns)
    bridge = _sim_bridge(getattr(ns, "scenario", None) or "push-pull", ns)
    return BridgeNode(
        bus, bridge, config, robot=settings.robot, service_id=settings.service_id, owns_bus=True
    )


# -- observer -------------------------------------------------------------------------
_OBSERVER_FLAGS = {"scenario": "--scenario", "delta": "--delta", "ori_threshold": "--ori-threshold"}


def add_observer_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--scenario --delta --ori-threshold``."""
    g = parser.add_argument_group("observer")
    g.add_argument("--scenario", default="push-pull", help="scenario (push-pull|pick-place)")
    g.add_argument("--delta", type=float, help="box-goal distance of 'at goal', m (default 0.15)")
    g.add_argument(
        "--ori-threshold", type=float, help="orientation error bound of 'at goal' (default 0.1)"
    )
    return parser


def _observer_config(ns: argparse.Namespace) -> ObserverConfig:
    scenario = _choice("--scenario", getattr(ns, "scenario", None) or "push-pull", STATE_OBSERVERS)
    if scenario != "push-pull":
        for field, flag in (("delta", "--delta"), ("ori_threshold", "--ori-threshold")):
            if getattr(ns, field, None) is not None:
                raise NodeOptionError(
                    f"{flag}: applies to push-pull; {scenario} uses its scenario's thresholds"
                )
    return _options(ObserverConfig, ns, _OBSERVER_FLAGS)


def make_observer(bus: Bus, settings: BusSettings, ns: argparse.Namespace) -> ObserverNode:
    """An :class:`ObserverNode`."""
    return ObserverNode(
        bus, _observer_config(ns), robot=settings.robot, service_id=settings.service_id,
        owns_bus=True,
    )  # fmt: skip


# -- aip ------------------------------------------------------------------------------
_AIP_FLAGS = {
    "scenario": "--scenario",
    "planner_period": "--planner-period",
    "every_observation": "--every-observation",
}


def add_aip_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--scenario --planner-period --every-observation``."""
    g = parser.add_argument_group("aip")
    g.add_argument("--scenario", default="push-pull", help="scenario (push-pull|pick-place)")
    g.add_argument("--planner-period", type=float, help="planner period in sim time, s (default 1)")
    g.add_argument(
        "--every-observation",
        action="store_true",
        default=None,
        help="answer every observation with the current plan (for m3p2i --plan-sync)",
    )
    return parser


def _aip_config(ns: argparse.Namespace) -> AipConfig:
    _choice("--scenario", getattr(ns, "scenario", None) or "push-pull", PLAN_INTERFACES)
    return _options(AipConfig, ns, _AIP_FLAGS)


def make_aip(bus: Bus, settings: BusSettings, ns: argparse.Namespace) -> AipNode:
    """An :class:`AipNode`."""
    return AipNode(
        bus, _aip_config(ns), robot=settings.robot, service_id=settings.service_id, owns_bus=True
    )


# -- disturbance ----------------------------------------------------------------------
def add_disturbance_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--scenario --script``."""
    g = parser.add_argument_group("disturbance")
    g.add_argument(
        "--scenario",
        default="push-pull",
        help="scenario (push-pull|pick-place); pick-place moves the cubes in its reactive case",
    )
    g.add_argument(
        "--script",
        metavar="PATH",
        help="JSON disturbance script (see services/disturbance/script.py); without it "
        "only disturbance/inject queries are served",
    )
    return parser


def _script(ns: argparse.Namespace) -> DisturbanceScript:
    scenario = _choice("--scenario", getattr(ns, "scenario", None) or "push-pull", SCHEDULERS)
    path = getattr(ns, "script", None)
    if path is None:
        return DisturbanceScript()
    if scenario != "push-pull":
        raise NodeOptionError(
            f"--script: disturbance scripts are push-pull's; {scenario} runs its own "
            "(the pick-place reactive case's hand)"
        )
    try:
        return DisturbanceScript.load(path)
    except ScriptError as exc:
        raise NodeOptionError(f"--script: {exc}") from None


def make_disturbance(bus: Bus, settings: BusSettings, ns: argparse.Namespace) -> DisturbanceNode:
    """A :class:`DisturbanceNode` of ``--scenario`` running ``--script``."""
    return DisturbanceNode(
        bus,
        _script(ns),
        scenario=getattr(ns, "scenario", None) or "push-pull",
        robot=settings.robot,
        service_id=settings.service_id,
        owns_bus=True,
    )


#: Node name -> factory ``(bus, settings, args) -> Service`` (the node owns the bus).
NODE_FACTORIES: dict[str, NodeFactory] = {
    "bridge": make_bridge,
    "observer": make_observer,
    "aip": make_aip,
    "disturbance": make_disturbance,
}

#: Node name -> ``add_arguments(parser)`` for the node's own options.
NODE_ARGUMENTS: dict[str, Callable[[argparse.ArgumentParser], argparse.ArgumentParser]] = {
    "bridge": add_bridge_arguments,
    "observer": add_observer_arguments,
    "aip": add_aip_arguments,
    "disturbance": add_disturbance_arguments,
}

_VALIDATORS: dict[str, Callable[[argparse.Namespace], object]] = {
    "bridge": _bridge_config,
    "observer": _observer_config,
    "aip": _aip_config,
    "disturbance": _script,
}


def _known(name: str) -> None:
    if name not in NODE_FACTORIES:
        raise NodeOptionError(f"unknown node {name!r}; known: {', '.join(sorted(NODE_FACTORIES))}")


def add_node_arguments(name: str, parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of node ``name`` to ``parser``."""
    _known(name)
    return NODE_ARGUMENTS[name](parser)


def validate_node_args(name: str, ns: argparse.Namespace) -> object:
    """Check the options of node ``name`` without opening a bus; return the parsed config.

    Raises:
        NodeOptionError: unknown node or a bad option value (named in the message).
    """
    _known(name)
    return _VALIDATORS[name](ns)
