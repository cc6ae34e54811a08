"""The node manifest: every service of the stack, its options, its factory and its keys.

One :class:`NodeSpec` per service names its options model (a pydantic model
whose fields are the ``m3p2i serve <name>`` flags and the ``M3P2I_<FIELD>``
environment variables of the containers), the factory that builds the node,
what it subscribes, publishes and answers (keys under ``m3p2i/<robot>/``
unless they start with ``pool/``), and which of the scenario's models add
flags of their own (the bridge: the episode options, as defaults of every
reset; the observer: the thresholds). ``m3p2i serve`` and ``m3p2i up`` read
it, the compose check compares docker-compose.yml with it, and the docs'
table of services is generated from it.
"""

from __future__ import annotations

import os
import re
import socket
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue, ValidationError, field_validator

from ..core.scenario import FieldError, Scenario
from ..scenarios.registry import DEFAULT_SCENARIO
from ..schemas.keys import validate_name
from ..schemas.messages import Name, ResetRequest
from .aip.node import AipConfig, AipNode
from .bridge.base import RobotBridge
from .bridge.hardware import check_bridge_class, load_bridge_class, load_hardware_config
from .bridge.node import AutoStart, BridgeConfig, BridgeNode
from .bridge.sim import SimBridge
from .disturbance.node import DisturbanceNode
from .disturbance.script import DisturbanceScript, ScriptError
from .m3p2i.node import ControllerNode, ControllerOptions
from .observer.node import ObserverNode
from .runtime.bus import Bus
from .runtime.config import BusSettings
from .runtime.service import Service
from .viewer.node import ViewerNode, ViewerOptions
from .worker.node import WorkerNode

__all__ = [
    "NODES",
    "ROUTER",
    "STACK",
    "AipOptions",
    "BridgeOptions",
    "ControllerNodeOptions",
    "DisturbanceOptions",
    "NodeSpec",
    "ObserverOptions",
    "ViewerNodeOptions",
    "WorkerOptions",
    "node_spec",
    "service_names",
]

ROUTER = "router"
_SCENARIO = Field(default=DEFAULT_SCENARIO, description="scenario name (see `m3p2i run --help`)")


class BridgeOptions(BridgeConfig):
    """``serve bridge``: the node's config, the scenario and the start-up reset."""

    scenario: Name = _SCENARIO
    control_period: float | None = Field(  # type: ignore[assignment]
        default=None,
        gt=0.0,
        le=10.0,
        description="lockstep: sim time per command, s (default: the scenario's)",
    )
    autostart: AutoStart | None = Field(
        default=None,
        description="reset to benchmark CASE,SEED at start (e.g. middle-corner,0); without "
        "it the bridge publishes nothing until a bridge/reset query",
        json_schema_extra={"metavar": "CASE,SEED"},
    )
    hardware: str | None = Field(
        default=None,
        description="run this RobotBridge subclass instead of the scenario's simulator: "
        "module:Class, file.py:Class or a name installed under the entry-point group "
        "m3p2i.bridges (realtime only; services/bridge/hardware.py)",
    )
    hardware_config: str | None = Field(
        default=None,
        description="JSON file for --hardware: 'bridge' (these options, under the flags) "
        "and 'robot' (the class's own settings)",
    )

    @field_validator("autostart", mode="before")
    @classmethod
    def _case_seed(cls, value: object) -> object:
        if not isinstance(value, str):
            return value
        case, _, seed = value.partition(",")
        try:
            return {"case": case.strip(), "seed": int(seed) if seed.strip() else 0}
        except ValueError:
            raise ValueError(f"expected CASE,SEED with SEED >= 0, got {value!r}") from None


class ObserverOptions(BaseModel):
    """``serve observer`` (the scenario's thresholds are flags of their own)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: Name = _SCENARIO


class AipOptions(AipConfig):
    """``serve aip``: the planner's period and repeats, and the scenario."""

    scenario: Name = _SCENARIO


class ControllerNodeOptions(ControllerOptions):
    """``serve m3p2i``: the controller's options, the scenario and its config overrides."""

    scenario: Name = _SCENARIO
    scenario_config: str | None = Field(
        default=None,
        description="JSON object of overrides to the scenario's config, merged into its "
        'defaults, e.g. \'{"sampling": {"fine_samples": 40}}\' (the workers get it too)',
    )


class WorkerOptions(BaseModel):
    """``serve worker``: a stateless rollout worker of a pool."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pool: Name = Field(default="default", description="pool name")
    worker_id: Name | None = Field(default=None, description="worker id (default the --id)")
    threads: int = Field(default=1, ge=1, description="rollout threads")
    max_samples: int = Field(default=4096, ge=1, description="largest batch")
    max_steps: int = Field(
        default=200_000, ge=1, description="most physics steps one request may take"
    )


class DisturbanceOptions(BaseModel):
    """``serve disturbance``: the scenario and an optional script."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: Name = _SCENARIO
    script: str | None = Field(
        default=None,
        description="JSON disturbance script (services/disturbance/script.py); without it "
        "only the scenario's own disturbances and disturbance/inject queries",
        json_schema_extra={"metavar": "PATH"},
    )


class ViewerNodeOptions(ViewerOptions):
    """``serve viewer``: the page's address and rates, and the scenario."""

    scenario: Name = _SCENARIO


@dataclass(frozen=True)
class Inputs:
    """What a factory builds from: the parsed options, the scenario (with the config
    overrides applied; None for the worker) and the episode option defaults."""

    options: BaseModel
    scenario: Scenario | None
    episode: Mapping[str, JsonValue]


Factory = Callable[[Bus, BusSettings, Inputs], Service]


@dataclass(frozen=True)
class NodeSpec:
    """One service of the stack (see the module docstring).

    scenario_flags: ``episode`` (the scenario's ``options_model``) or ``observer``
    (its observer thresholds) add flags; in_stack: started by ``m3p2i up``;
    off_path: off the control path (run at a lower CPU priority in the local stack);
    compose: a service of docker-compose.yml (the live view is started by hand or
    ``up --viewer``).
    """

    name: str
    summary: str
    options: type[BaseModel]
    build: Factory
    subscribes: tuple[str, ...] = ()
    publishes: tuple[str, ...] = ()
    answers: tuple[str, ...] = ()
    scenario_flags: Literal["none", "episode", "observer"] = "none"
    in_stack: bool = True
    off_path: bool = False
    check: Callable[[Inputs], None] | None = None
    compose: bool = True


def _scenario(inputs: Inputs) -> Scenario:
    assert inputs.scenario is not None, "this node needs a scenario"
    return inputs.scenario


#: BridgeOptions fields that are not the node's config.
_NOT_CONFIG = {"scenario", "control_period", "autostart", "hardware", "hardware_config"}


def _bridge_config(inputs: Inputs) -> BridgeConfig:
    opts = inputs.options
    assert isinstance(opts, BridgeOptions)
    period = opts.control_period or _scenario(inputs).cfg.control_period
    values = opts.model_dump(exclude=_NOT_CONFIG)
    return BridgeConfig(**values, control_period=period, autostart=opts.autostart)


@dataclass(frozen=True)
class _Hardware:
    """A checked ``--hardware`` bridge: the class, the node's inputs (its scenario, the
    options: flags over the config file's ``bridge`` section) and the robot's settings."""

    cls: type[RobotBridge]
    inputs: Inputs
    robot: Mapping[str, JsonValue]


def _hardware(inputs: Inputs) -> _Hardware:
    """Load and check the ``--hardware`` bridge (FieldError naming the option)."""
    opts = inputs.options
    assert isinstance(opts, BridgeOptions) and opts.hardware is not None
    cls = load_bridge_class(opts.hardware)
    file = load_hardware_config(opts.hardware_config)
    refused = sorted(set(file.bridge) & {"hardware", "hardware_config"})
    if refused:
        raise FieldError("hardware_config", f"bridge.{refused[0]}: not in the file itself")
    given = opts.model_dump(include=opts.model_fields_set)  # flags and M3P2I_* win
    try:
        merged = BridgeOptions.model_validate({**file.bridge, **given})
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        msg = str(err["msg"]).removeprefix("Value error, ")
        raise FieldError("hardware_config", f"bridge.{where}: {msg}" if where else msg) from None
    scenario = check_bridge_class(cls, merged.clock)
    if "scenario" in merged.model_fields_set and merged.scenario != scenario.name:
        raise FieldError("scenario", f"{cls.__name__} runs {scenario.name!r}, not "
                         f"{merged.scenario!r}")  # fmt: skip
    if inputs.episode:
        raise FieldError(
            next(iter(inputs.episode)),
            "an episode option sets the simulator's start; a hardware bridge takes its "
            "settings from --hardware-config",
        )
    try:
        cls.check_config(file.robot)
    except FieldError as exc:
        raise FieldError("hardware_config", str(exc)) from None
    if merged.autostart is not None and merged.autostart.case not in scenario.cases:
        raise FieldError("autostart", f"unknown {scenario.name} case {merged.autostart.case!r}; "
                         f"known: {', '.join(scenario.cases)}")  # fmt: skip
    checked = Inputs(merged, scenario, {})
    config = _bridge_config(checked)
    for name in ("ctrl_min", "ctrl_max"):
        values = getattr(config, name)
        if values is not None and len(values) != cls.nu:
            raise FieldError(name, f"needs {cls.nu} limits, one per command channel")
    if config.guard is not None:
        try:
            config.guard.check_size(scenario.state_size[0])
        except ValueError as exc:
            raise FieldError("guard", str(exc).removeprefix("guard: ")) from None
    return _Hardware(cls, checked, file.robot)


def _check_bridge(inputs: Inputs) -> None:
    opts = inputs.options
    assert isinstance(opts, BridgeOptions)
    if opts.hardware is not None:
        _hardware(inputs)
        return
    if opts.hardware_config is not None:
        raise FieldError("hardware_config", "only with --hardware")
    scenario = _scenario(inputs)
    bridge = SimBridge(scenario, inputs.episode)
    if opts.autostart is not None:
        request = ResetRequest(
            scenario=scenario.name, case=opts.autostart.case, seed=opts.autostart.seed
        )
        try:
            bridge.check_reset(request)
        except FieldError as exc:
            raise FieldError("autostart", str(exc)) from None
    else:
        try:  # the default options alone, on the default case
            bridge.check_reset(ResetRequest(scenario=scenario.name, case=scenario.default_case))
        except FieldError as exc:
            if exc.field != "case":
                raise


def _build_bridge(bus: Bus, settings: BusSettings, inputs: Inputs) -> Service:
    opts = inputs.options
    assert isinstance(opts, BridgeOptions)
    bridge: RobotBridge
    if opts.hardware is not None:
        hw = _hardware(inputs)
        bridge = hw.cls.from_config(hw.robot)
        if (bridge.nu, bridge.state_size) != (hw.cls.nu, hw.cls.state_size):
            raise ValueError(f"{hw.cls.__name__}: its nu / state_size changed when it was built")
        inputs = hw.inputs
    else:
        bridge = SimBridge(_scenario(inputs), inputs.episode)
    return BridgeNode(
        bus, bridge, _bridge_config(inputs), robot=settings.robot,
        service_id=settings.service_id, owns_bus=True,
    )  # fmt: skip


def _build_observer(bus: Bus, settings: BusSettings, inputs: Inputs) -> Service:
    return ObserverNode(
        bus, _scenario(inputs), robot=settings.robot, service_id=settings.service_id,
        owns_bus=True,
    )  # fmt: skip


def _build_aip(bus: Bus, settings: BusSettings, inputs: Inputs) -> Service:
    opts = inputs.options
    assert isinstance(opts, AipOptions)
    config = AipConfig(**opts.model_dump(exclude={"scenario"}))
    return AipNode(
        bus, _scenario(inputs), config, robot=settings.robot, service_id=settings.service_id,
        owns_bus=True,
    )  # fmt: skip


def _build_controller(bus: Bus, settings: BusSettings, inputs: Inputs) -> Service:
    opts = inputs.options
    assert isinstance(opts, ControllerNodeOptions)
    options = ControllerOptions(**opts.model_dump(exclude={"scenario", "scenario_config"}))
    return ControllerNode(
        bus, _scenario(inputs), robot=settings.robot, service_id=settings.service_id,
        options=options, owns_bus=True,
    )  # fmt: skip


def _script(inputs: Inputs) -> DisturbanceScript:
    opts = inputs.options
    assert isinstance(opts, DisturbanceOptions)
    if opts.script is None:
        return DisturbanceScript()
    try:
        return DisturbanceScript.load(Path(opts.script))
    except ScriptError as exc:
        raise FieldError("script", str(exc)) from None


def _check_disturbance(inputs: Inputs) -> None:
    from .disturbance.script import check_script

    try:
        check_script(_script(inputs), _scenario(inputs))
    except ScriptError as exc:
        raise FieldError("script", str(exc)) from None


def _build_disturbance(bus: Bus, settings: BusSettings, inputs: Inputs) -> Service:
    return DisturbanceNode(
        bus, _scenario(inputs), _script(inputs), robot=settings.robot,
        service_id=settings.service_id, owns_bus=True,
    )  # fmt: skip


def _build_viewer(bus: Bus, settings: BusSettings, inputs: Inputs) -> Service:
    opts = inputs.options
    assert isinstance(opts, ViewerNodeOptions)
    options = ViewerOptions(**opts.model_dump(exclude={"scenario"}))
    return ViewerNode(
        bus, _scenario(inputs), options, robot=settings.robot,
        service_id=settings.service_id, owns_bus=True,
    )  # fmt: skip


def _build_worker(bus: Bus, settings: BusSettings, inputs: Inputs) -> Service:
    opts = inputs.options
    assert isinstance(opts, WorkerOptions)
    service_id = settings.service_id
    if service_id == "0" and opts.worker_id is None:
        # unnamed workers (docker-compose --scale worker=N) must not share one key
        host = re.sub(r"[^A-Za-z0-9_.-]", "-", socket.gethostname())[:40] or "host"
        service_id = f"{host}-{os.getpid()}"
    worker_id = validate_name(opts.worker_id or service_id, "worker id")
    return WorkerNode(
        bus, robot=settings.robot, service_id=service_id, pool=opts.pool, worker_id=worker_id,
        threads=opts.threads, max_samples=opts.max_samples, max_steps=opts.max_steps,
        owns_bus=True,
    )  # fmt: skip


NODES: dict[str, NodeSpec] = {
    spec.name: spec
    for spec in (
        NodeSpec(
            "bridge",
            "the robot's world: a simulated scenario stepped in realtime or lock-step, "
            "or a robot of yours (--hardware)",
            BridgeOptions,
            _build_bridge,
            subscribes=("cmd",),
            publishes=("state", "disturbance"),
            answers=("bridge/reset", "bridge/disturbance", "bridge/estop", "bridge/status"),
            scenario_flags="episode",
            check=_check_bridge,
        ),
        NodeSpec(
            "observer",
            "State -> the scenario's symbolic Observation",
            ObserverOptions,
            _build_observer,
            subscribes=("state",),
            publishes=("observation",),
            scenario_flags="observer",
            off_path=True,
        ),
        NodeSpec(
            "aip",
            "the Active Inference planner: Observation -> Plan alternatives",
            AipOptions,
            _build_aip,
            subscribes=("observation",),
            publishes=("plan",),
            answers=("planner/state",),
            off_path=True,
        ),
        NodeSpec(
            "m3p2i",
            "the multi-modal MPPI controller: State + Plan -> Command, rollouts on the pool",
            ControllerNodeOptions,
            _build_controller,
            subscribes=("state", "plan"),
            publishes=("cmd",),
            answers=("controller/state", "controller/config"),
        ),
        NodeSpec(
            "disturbance",
            "scripted, the scenario's own and injected disturbances",
            DisturbanceOptions,
            _build_disturbance,
            subscribes=("state", "observation"),
            answers=("disturbance/inject",),
            off_path=True,
            check=_check_disturbance,
        ),
        NodeSpec(
            "worker",
            "a stateless rollout worker: RolloutRequest -> step costs",
            WorkerOptions,
            _build_worker,
            answers=("pool/<pool>/worker/<id>",),
            in_stack=False,
        ),
        NodeSpec(
            "viewer",
            "the live view in a browser (read-only): the scene in 3D, the best rollouts, "
            "the plan, the weight shares and the controller's rate (asks controller/state)",
            ViewerNodeOptions,
            _build_viewer,
            subscribes=("state", "plan"),
            in_stack=False,
            compose=False,
        ),
    )
}

#: The services ``m3p2i up`` starts (the stack of one robot), in start order.
STACK: tuple[str, ...] = tuple(name for name, spec in NODES.items() if spec.in_stack)


def service_names() -> tuple[str, ...]:
    """Every service ``m3p2i serve`` runs: the router and the nodes."""
    return (ROUTER, *NODES)


def node_spec(name: str) -> NodeSpec:
    """The spec of node ``name``; KeyError listing the known services."""
    try:
        return NODES[name]
    except KeyError:
        raise KeyError(f"unknown service {name!r}; known: {', '.join(service_names())}") from None
