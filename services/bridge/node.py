"""The bridge node: a :class:`RobotBridge` on the bus.

Keys (robot namespace ``m3p2i/<robot>/``):

- publishes :class:`State` on ``state`` (qpos, qvel and the bridge's extras,
  e.g. ``goal`` (2,), ``box_pose`` (7,), ``dyn_pos`` (2,), ``dyn_vel`` (2,));
- subscribes :class:`Command` on ``cmd`` (handled on the transport's thread:
  the handler checks the command, stores it and wakes the clock thread, which
  applies it; see :meth:`~m3p2i_aip.services.runtime.Bus.subscribe`);
- answers ``bridge/reset`` (:class:`ResetRequest` -> :class:`ResetReply`),
  ``bridge/disturbance`` (:class:`Disturbance` -> :class:`Ack`: applied, or the
  robot's reason not to), ``bridge/estop`` (:class:`Estop` -> :class:`Ack`) and
  ``bridge/status`` (:class:`InfoRequest` -> :class:`BridgeStatus`: driving, or
  held and why);
- publishes every disturbance it applied on ``disturbance``.

Safety, whatever the controller sends: a command of the wrong shape or not
finite is refused; one for a sim time ahead of the bridge's clock (no State of
that time was published yet) is refused; every value is clamped to the robot's
command limits (``RobotBridge.ctrl_limits``, or the config's ``ctrl_min`` /
``ctrl_max``), counted in ``clamped``. The emergency stop holds the robot at
once (within the tick) and keeps it held (commands are counted and dropped)
until cleared. The guard (:mod:`.guard`: limits on qpos entries and a workspace
box, ``RobotBridge.guard_limits`` or the config's ``guard``) checks every
reading before its State goes out; a violation, or a reading of the wrong size,
holds the robot at once and keeps it held like the emergency stop, until
``bridge/estop`` clears it (``engage=False`` clears both) or a reset; the
reason is logged, counted on the ``state`` key (Health ``rejected``,
``refusals()``) and in ``bridge/status``. All refusals are counted on their key
and logged once per cause.

Nothing is published before the first successful reset (or the ``autostart``
reset made at start). Every reset increases the episode id; commands of
another episode are dropped.

Clock modes:

``realtime``
    The robot runs paced to wall time: every ``1 / state_rate`` s of wall time
    the bridge applies the newest command, advances the same amount of sim
    time and publishes a State. A command that carries a plan (``Command.plan``,
    the sequence the controller evaluated, row k for ``plan_start + k plan_step``)
    is played: each tick applies the row of its sim time, so that an iteration
    that overran its period leaves the robot on the controller's later steps, not
    on its first one; past the plan's last row the robot is held. A command is
    fresh for ``command_timeout`` s of wall time after it was *received* (the
    bridge's monotonic clock, so sender clocks need not agree); when the newest
    command is older, or none came this episode, the robot is held still (zero
    velocity, suction off).
    The bridge also follows the controllers' liveliness tokens: when the last
    one goes (its process died), it holds at the next tick instead of after
    the timeout. A command older than the one it holds (by ``for_sim_time``)
    or the same one again is ignored, so a stale or replayed command cannot
    take the robot back.

``lockstep`` (simulated robots only)
    1. The bridge publishes the State of sim time ``t``.
    2. It waits for a Command with ``episode`` equal to the State's episode and
       ``for_sim_time == t`` (within 1e-6 s); others are ignored.
    3. On that command it steps exactly ``control_period`` s of sim time with
       it and goes to 1 with ``t + control_period``.
    4. If none comes within ``lockstep_wait`` s of wall time it republishes
       the same State (new ``seq``, same ``sim_time``) and waits again -- or,
       only with ``lockstep_on_timeout = "hold-step"``, holds the robot and
       steps one period without a command; with ``"play-plan"`` it steps one
       period on the row of that time of the last command's plan (hold-step past
       its end).
    A reset ends the wait at once and starts again at 1 with the new episode.

Every State goes on ``state``; the paced stream ``state/paced`` carries the same
States at the control period (in realtime the first of each ``control_period`` of sim
time, in lock-step every one), for the services that work at the control rate: the
observer, the injector and a follower receive a quarter of the States of a 100 Hz
bridge, the controller all of them (it plans from the newest).

These decisions are :class:`~.logic.BridgeLogic`'s, which runs without transport (its
:class:`~.logic.Tick` names what the robot does at each tick: drive with a command, or
hold and why; republish or hold-step in lock-step); this node turns the bus's callbacks
into calls on it, does to the robot what it answers, and publishes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Generic, Literal, TypeVar, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ...core.scenario import FieldError
from ...schemas.keys import validate_name
from ...schemas.messages import (
    Ack,
    BridgeStatus,
    Command,
    Disturbance,
    Estop,
    InfoRequest,
    ResetReply,
    ResetRequest,
    State,
)
from ..runtime.bus import Bus, Publisher
from ..runtime.service import Service
from .base import RobotBridge
from .guard import GuardConfig, parse_guard
from .logic import (
    Apply,
    BridgeLogic,
    BridgeSettings,
    Refusal,
    command_limits,
    guard_limits,
)

__all__ = ["AutoStart", "BridgeConfig", "BridgeNode"]

T = TypeVar("T")


class AutoStart(BaseModel):
    """The reset made when the node starts (``--autostart CASE,SEED``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    case: str = Field(min_length=1)
    seed: int = Field(default=0, ge=0)


class BridgeConfig(BaseModel):
    """Options of the bridge node (see the module docstring for the clock modes).

    Attributes:
        clock: ``realtime`` or ``lockstep``.
        state_rate: realtime State rate (and sim step per tick = 1 / rate), Hz.
        command_timeout: realtime: a command older than this holds the robot, s wall.
        control_period: sim time per command in lockstep, and the period of the paced
            stream (``state/paced``), s.
        lockstep_wait: lockstep: wall time waited for a command before acting, s.
        lockstep_on_timeout: lockstep: ``republish`` the State (default),
            ``hold-step`` (hold and step one period without a command) or ``play-plan``
            (step one period on the next row of the last command's plan, hold-step
            past its end).
        autostart: reset made at start, else the bridge waits for a reset query.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    clock: Literal["realtime", "lockstep"] = Field(
        default="realtime",
        description="realtime: paced to wall time; lockstep: one control period per command",
    )
    state_rate: float = Field(
        default=100.0, gt=0.0, le=1000.0, description="realtime State rate, Hz"
    )
    command_timeout: float = Field(
        default=0.2,
        gt=0.0,
        le=60.0,
        description="realtime: hold the robot when the newest command is older, s",
    )
    control_period: float = Field(
        default=0.04,
        gt=0.0,
        le=10.0,
        description="lockstep: sim time per command; the paced State stream's period, s",
    )
    lockstep_wait: float = Field(
        default=2.0,
        gt=0.0,
        le=600.0,
        description="lockstep: wall time to wait for a command before --lockstep-on-timeout, s",
    )
    lockstep_on_timeout: Literal["republish", "hold-step", "play-plan"] = Field(
        default="republish",
        description="lockstep without a command: republish the same State, hold the robot "
        "and step one period, or step one period on the next row of the last command's plan",
    )
    ctrl_min: list[float] | None = Field(
        default=None, description="lower command limits, one per channel (default: the robot's)"
    )
    ctrl_max: list[float] | None = Field(
        default=None, description="upper command limits, one per channel (default: the robot's)"
    )
    guard: GuardConfig | None = Field(
        default=None,
        description="joint limits and workspace box that hold the robot, as JSON, e.g. "
        '\'{"qpos_limits": [{"index": 0, "min": -3.8, "max": 3.8}], "workspace": {"coords": '
        '[0, 1], "min": [-3.8, -3.8], "max": [3.8, 3.8]}}\' (default: the robot\'s)',
    )
    autostart: AutoStart | None = None

    @field_validator("guard", mode="before")
    @classmethod
    def _guard_json(cls, value: object) -> object:
        return parse_guard(value)

    @model_validator(mode="after")
    def _check(self) -> BridgeConfig:
        if self.autostart is not None:
            validate_name(self.autostart.case, "autostart case")
        for name in ("ctrl_min", "ctrl_max"):
            values = getattr(self, name)
            if values is not None and not all(np.isfinite(v) for v in values):
                raise ValueError(f"{name}: every limit must be finite")
        if self.ctrl_min is not None and self.ctrl_max is not None:
            if len(self.ctrl_min) != len(self.ctrl_max):
                raise ValueError("ctrl_max: needs as many limits as ctrl_min")
            if any(lo > hi for lo, hi in zip(self.ctrl_min, self.ctrl_max, strict=True)):
                raise ValueError("ctrl_max: every upper limit must be >= its lower limit")
        return self


class _OfLogic(Generic[T]):
    """A read-only attribute of the node that is its logic's (``node.steps`` is
    ``node.logic.steps``): the counters and flags monitors and tests read."""

    def __set_name__(self, owner: type, name: str) -> None:
        self._name = name

    def __get__(self, node: BridgeNode | None, owner: type | None = None) -> T:
        if node is None:
            raise AttributeError(f"{self._name}: an attribute of a BridgeNode's logic")
        return cast(T, getattr(node.logic, self._name))

    def __set__(self, node: BridgeNode, value: T) -> None:
        raise AttributeError(f"{self._name} is the logic's: read-only on the node")


class BridgeNode(Service):
    """Publishes the robot's State, applies Commands and Disturbances, answers resets.

    Args:
        bus: the bus.
        bridge: the robot (e.g. :class:`~.sim.SimBridge`).
        config: node options.
        robot: robot namespace.
        service_id: instance id.
        health_period: seconds between Health messages.
        owns_bus: close the bus on shutdown.

    ``logic`` (:class:`~.logic.BridgeLogic`) decides what the robot does; its counters
    and flags read here too (``node.steps`` is ``node.logic.steps``), for monitoring or
    tests: republished, steps, timeout_steps, held_ticks, clamped, dropped, estopped,
    estop_reason, guard_reason, guard_trips, command_latency (sent in every State),
    holding, driving, held_by, episode. The node's own: published: States published;
    disturbances: disturbances applied.
    """

    episode = _OfLogic[int]()
    holding = _OfLogic[bool]()
    driving = _OfLogic[bool]()
    held_by = _OfLogic[Literal["", "estop", "guard", "watchdog"]]()
    republished = _OfLogic[int]()
    steps = _OfLogic[int]()
    timeout_steps = _OfLogic[int]()
    held_ticks = _OfLogic[int]()
    clamped = _OfLogic[int]()
    dropped = _OfLogic[int]()
    estopped = _OfLogic[bool]()
    estop_reason = _OfLogic[str]()
    guard_reason = _OfLogic[str]()
    guard_trips = _OfLogic[int]()
    command_latency = _OfLogic[float | None]()

    def __init__(
        self,
        bus: Bus,
        bridge: RobotBridge,
        config: BridgeConfig | None = None,
        *,
        robot: str,
        service_id: str = "0",
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        super().__init__(
            bus,
            "bridge",
            robot=robot,
            service_id=service_id,
            health_period=health_period,
            owns_bus=owns_bus,
        )
        self.bridge = bridge
        self.config = c = config or BridgeConfig()
        if c.clock == "lockstep" and not bridge.simulated:
            raise ValueError(
                f"clock 'lockstep' needs a simulated robot, not {type(bridge).__name__}"
            )
        settings = BridgeSettings(
            robot=self.keys.robot, clock=c.clock, command_timeout=c.command_timeout,
            control_period=c.control_period, lockstep_wait=c.lockstep_wait,
            lockstep_on_timeout=c.lockstep_on_timeout,
            limits=command_limits(bridge, c.ctrl_min, c.ctrl_max),
            guard=guard_limits(bridge, c.guard), state_size=bridge.state_size,
        )  # fmt: skip
        self.logic = BridgeLogic(settings, bridge.check_ctrl, log=self.log)
        # _world serialises the robot's calls and the logic's ticks; the command handler,
        # on the transport's thread, takes only the logic's own lock, so that it never
        # waits for a world step
        self._world = threading.Condition()
        self._state_pub: Publisher[State] | None = None
        self._paced_pub: Publisher[State] | None = None
        self._applied_pub: Publisher[Disturbance] | None = None
        self._thread: threading.Thread | None = None
        self.published = 0
        self.disturbances = 0

    @property
    def limits(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The command limits (nu,) x 2 every command is clamped to (None: none)."""
        return self.logic.settings.limits

    @property
    def guard(self) -> GuardConfig | None:
        """The guard every reading is checked by (None: it checks nothing)."""
        return self.logic.settings.guard

    # -- Service hooks --------------------------------------------------------------
    def setup(self) -> None:
        """Declare the State publisher, the Command/Disturbance subscriptions, the reset
        queryable; make the autostart reset; start the clock thread."""
        self._state_pub = self.bus.publisher(self.keys.state, State, control=True)
        self._paced_pub = self.bus.publisher(self.keys.state_paced, State, control=True)
        # the handler only stores the command and wakes the clock thread: on the
        # transport's thread, one thread hand-off less per control step
        self.bus.subscribe(self.keys.cmd, Command, self._on_command, on_transport_thread=True)
        self.bus.subscribe_liveliness(
            self.keys.liveliness_service("m3p2i"), self.logic.controller_token
        )
        self._applied_pub = self.bus.publisher(self.keys.disturbance, Disturbance)
        self.bus.queryable(
            self.keys.bridge_reset, ResetRequest, ResetReply, self._on_reset, max_rate=20.0
        )
        self.bus.queryable(
            self.keys.bridge_disturbance, Disturbance, Ack, self._on_disturbance, max_rate=50.0
        )
        self.bus.queryable(self.keys.bridge_estop, Estop, Ack, self._on_estop)
        self.bus.queryable(
            self.keys.bridge_status, InfoRequest, BridgeStatus, self._on_status, max_rate=20.0
        )
        auto = self.config.autostart
        if auto is not None:
            reply = self._on_reset(
                ResetRequest(scenario=self.bridge.scenario, case=auto.case, seed=auto.seed)
            )
            if not reply.ok:
                raise ValueError(f"--autostart {auto.case},{auto.seed}: {reply.error}")
        loop = self._lockstep_loop if self.config.clock == "lockstep" else self._realtime_loop
        self._thread = threading.Thread(target=self._guard(loop), name="bridge:clock", daemon=True)
        self._thread.start()

    def teardown(self) -> None:
        """Stop the clock thread and hold the robot."""
        with self._world:
            self._world.notify_all()
        self.logic.wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        with self._world:
            self.bridge.hold()

    # -- handlers -------------------------------------------------------------------
    def _refused(self, refusal: Refusal) -> None:
        key = {"cmd": self.keys.cmd, "state": self.keys.state,
               "estop": self.keys.bridge_estop}[refusal.stream]  # fmt: skip
        self.reject(key, refusal.reason, counter=refusal.counter)

    def _on_command(self, cmd: Command) -> None:
        refusal = self.logic.offer_command(cmd)
        if refusal is not None:
            self._refused(refusal)

    def _on_disturbance(self, disturbance: Disturbance) -> Ack:
        """Apply ``disturbance``; the Ack says so, or why not (the robot's reason)."""
        key = self.keys.bridge_disturbance
        if disturbance.robot != self.keys.robot:
            why = f"robot: this bridge is {self.keys.robot!r}'s, not {disturbance.robot!r}'s"
            self.reject(key, why)
            return Ack(ok=False, error=why)
        with self._world:
            if self.logic.episode == 0:
                self.reject(key, "no episode yet")
                return Ack(ok=False, error="episode: no episode yet")
            try:
                self.bridge.apply_disturbance(disturbance)
            except FieldError as exc:
                self.reject(key, str(exc))
                return Ack(ok=False, error=str(exc))
            self.disturbances += 1
            applied = disturbance.model_copy(update={"sim_time": self.logic.sim_time})
        assert self._applied_pub is not None
        self._applied_pub.put(applied.model_copy(update={"seq": self._applied_pub.next_seq()}))
        self.log.info("applied %s on %s", disturbance.kind, disturbance.target)
        return Ack(ok=True)

    def _on_estop(self, request: Estop) -> Ack:
        """Engage or clear the emergency stop: engaged, the robot is held at once (and
        the clock thread holds it at every tick); cleared, the guard's hold goes too."""
        with self._world:
            refusal = self.logic.estop(request)
            if refusal is None:
                if request.engage:
                    self.bridge.hold()
                self.status = "degraded" if request.engage else "ok"
                self._world.notify_all()
        if refusal is not None:
            self._refused(refusal)
            return Ack(ok=False, error=refusal.reason)
        return Ack(ok=True)

    def _on_status(self, request: InfoRequest) -> BridgeStatus:
        with self._world:
            return self.logic.status()

    def _on_reset(self, request: ResetRequest) -> ResetReply:
        with self._world:
            try:
                episode = self.bridge.reset(request)
            except FieldError as exc:
                self.log.warning("reset refused: %s", exc)
                return ResetReply(ok=False, error=str(exc), episode=self.logic.episode)
            except Exception as exc:
                self.log.exception("reset failed")
                return ResetReply(
                    ok=False, error=f"{type(exc).__name__}: {exc}", episode=self.logic.episode
                )
            guard = self.logic.reset(episode)
            if guard and not self.logic.estopped:
                self.status = "ok"
            self._world.notify_all()
        self.log.info("reset: episode %d (%s, seed %d)", episode, request.case, request.seed)
        return ResetReply(ok=True, episode=episode)

    # -- clock ----------------------------------------------------------------------
    def _guard(self, loop: Callable[[], None]) -> Callable[[], None]:
        """Run ``loop`` until stop; an unexpected error is logged and the loop restarted."""

        def run() -> None:
            while not self.stop_event.is_set():
                try:
                    loop()
                except Exception:
                    self.log.exception("clock loop failed; restarting in 0.5 s")
                    self.status = "degraded"
                    self.stop_event.wait(0.5)

        return run

    def _publish_state(self) -> float:
        """Publish the current State (``_world`` held); return its sim time."""
        assert self._state_pub is not None and self._paced_pub is not None
        qpos, qvel, extras, sim_time = self.bridge.read_state()
        qpos, qvel = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
        trip = self.logic.reading(qpos, qvel, sim_time)
        if trip is not None:  # held before the State that shows it goes out
            self.bridge.hold()
            self.status = "degraded"
            self._refused(trip)
        state = State(
            seq=self._state_pub.next_seq(),
            sim_time=sim_time,
            robot=self.keys.robot,
            scenario=self.bridge.scenario,
            episode=self.logic.episode,
            qpos=qpos,
            qvel=qvel,
            extras={k: np.asarray(v, dtype=np.float64) for k, v in extras.items()},
            command_latency=self.logic.command_latency,
        )
        self._state_pub.put(state)
        self.published += 1
        if self.logic.paced(sim_time):
            self._paced_pub.put(state)
        return sim_time

    def _realtime_loop(self) -> None:
        period = 1.0 / self.config.state_rate
        logic = self.logic
        next_tick = time.monotonic()
        while not self.stop_event.is_set():
            with self._world:
                if logic.episode == 0:
                    self._world.wait(0.1)
                    next_tick = time.monotonic()
                    continue
                tick = logic.command_at(time.monotonic(), logic.sim_time)
                if tick.apply is Apply.DRIVE:
                    self.bridge.apply_command(tick.ctrl)
                else:
                    self.bridge.hold()
                if self.bridge.simulated:
                    self.bridge.advance(period)
                self._publish_state()
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < -period:  # fell behind (slow machine): do not try to catch up
                next_tick = time.monotonic()
            elif delay > 0:
                self.stop_event.wait(delay)

    def _lockstep_loop(self) -> None:
        period = self.config.control_period
        logic = self.logic
        while not self.stop_event.is_set():
            with self._world:
                if logic.episode == 0:
                    self._world.wait(0.1)
                    continue
                episode = logic.episode
                sim_time = self._publish_state()
            cmd = logic.await_command(episode, sim_time, self.stop_event)
            with self._world:
                if self.stop_event.is_set():
                    continue
                tick = logic.lockstep_step(episode, sim_time, cmd)
                if tick.apply is Apply.DRIVE:
                    self.bridge.apply_command(tick.ctrl)
                    self.bridge.advance(period)
                    logic.used(tick)
                elif tick.apply is Apply.PLAN_STEP:
                    self.bridge.apply_command(tick.ctrl)
                    self.bridge.advance(period)
                elif tick.apply is Apply.HOLD_STEP:
                    self.bridge.hold()
                    self.bridge.advance(period)
