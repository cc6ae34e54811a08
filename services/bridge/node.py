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
    time and publishes a State. A command is fresh for ``command_timeout`` s
    of wall time after it was *received* (the bridge's monotonic clock, so
    sender clocks need not agree); when the newest command is older, or none
    came this episode, the robot is held still (zero velocity, suction off).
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
       steps one period without a command.
    A reset ends the wait at once and starts again at 1 with the new episode.

Every State goes on ``state``; the paced stream ``state/paced`` carries the same
States at the control period (in realtime the first of each ``control_period`` of sim
time, in lock-step every one), for the services that work at the control rate: the
observer, the injector and a follower receive a quarter of the States of a 100 Hz
bridge, the controller all of them (it plans from the newest).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Literal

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

__all__ = ["AutoStart", "BridgeConfig", "BridgeNode"]

#: Two sim times closer than this are the same tick, s.
SIM_TIME_TOLERANCE = 1e-6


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
        lockstep_on_timeout: lockstep: ``republish`` the State (default) or
            ``hold-step`` (hold and step one period without a command).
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
    lockstep_on_timeout: Literal["republish", "hold-step"] = Field(
        default="republish",
        description="lockstep without a command: republish the same State or hold the robot "
        "and step one period",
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

    Attributes (counters, read them for monitoring or tests):
        published: States published; republished: lockstep re-sends of a State;
        steps: lockstep steps taken on a command; timeout_steps: lockstep
        ``hold-step`` steps; held_ticks: realtime ticks spent holding;
        disturbances: disturbances applied; clamped: commands clamped to the limits;
        estopped: whether the emergency stop holds the robot; guard_reason: why the
        guard holds it ("" when it does not); guard_trips: times it tripped; dropped:
        commands dropped while either held it; command_latency: realtime: s of sim
        time from the newest applied command's ``for_sim_time`` to the tick that
        first applied it (sent in every State; ``None`` before one, in lock-step).
    """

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
        self.config = config or BridgeConfig()
        if self.config.clock == "lockstep" and not bridge.simulated:
            raise ValueError(
                f"clock 'lockstep' needs a simulated robot, not {type(bridge).__name__}"
            )
        # _cond guards the world and the episode; _cmd_came (its own lock, taken
        # after _cond when both are) guards the command slot, so that the command
        # handler, on the transport's thread, never waits for a world step
        self._cond = threading.Condition()
        self._cmd_came = threading.Condition()
        self._episode = 0
        self._cmd: Command | None = None
        self._cmd_received = 0.0
        self._state_pub: Publisher[State] | None = None
        self._paced_pub: Publisher[State] | None = None
        self._paced_at: tuple[int, int] = (0, -1)  # (episode, control period) last paced
        self._applied_pub: Publisher[Disturbance] | None = None
        self._thread: threading.Thread | None = None
        self.holding = True
        self.published = 0
        self.republished = 0
        self.steps = 0
        self.timeout_steps = 0
        self.held_ticks = 0
        self.disturbances = 0
        self.clamped = 0
        self.estopped = False
        self.estop_reason = ""
        self.guard_reason = ""  # why the guard holds the robot ("" when it does not)
        self.guard_trips = 0
        self.dropped = 0  # commands dropped while the emergency stop or the guard held
        self.driving = False
        self._controllers: set[str] = set()
        self.limits = self._limits()
        self.guard = self._guard_config()
        self.command_latency: float | None = None
        self._applied: Command | None = None  # the newest command applied (realtime)
        self._sim_time = 0.0  # of the newest State: the world's time until the next step

    @property
    def episode(self) -> int:
        """Current episode id (0 before the first reset)."""
        return self._episode

    def _limits(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The command limits (nu,) x 2: the config's where given, else the robot's."""
        robot = self.bridge.ctrl_limits()
        nu = self.bridge.nu
        lo = None if robot is None else np.asarray(robot[0], np.float64)
        hi = None if robot is None else np.asarray(robot[1], np.float64)
        cfg = self.config
        if cfg.ctrl_min is not None:
            lo = np.asarray(cfg.ctrl_min, np.float64)
        if cfg.ctrl_max is not None:
            hi = np.asarray(cfg.ctrl_max, np.float64)
        if lo is None and hi is None:
            return None
        lo = np.full(nu, -np.inf) if lo is None else lo
        hi = np.full(nu, np.inf) if hi is None else hi
        if lo.shape != (nu,) or hi.shape != (nu,):
            raise ValueError(f"ctrl_min/ctrl_max: need {nu} limits, one per command channel")
        return lo, hi

    def _guard_config(self) -> GuardConfig | None:
        """The guard: the config's if given, else the robot's (None when it checks nothing)."""
        guard = self.config.guard if self.config.guard is not None else self.bridge.guard_limits()
        if guard is None or guard.empty:
            return None
        if self.bridge.state_size is not None:
            guard.check_size(self.bridge.state_size[0])
        return guard

    def _reading_problem(self, qpos: np.ndarray, qvel: np.ndarray) -> str | None:
        """Why a reading must hold the robot: the wrong sizes for the robot's declared
        ``state_size``, or outside the guard's limits; None when it may drive."""
        size = self.bridge.state_size
        if size is not None and (qpos.shape != (size[0],) or qvel.shape != (size[1],)):
            return (
                f"the robot's reading has qpos {qpos.shape} and qvel {qvel.shape}, not "
                f"({size[0]},) and ({size[1]},)"
            )
        return None if self.guard is None else self.guard.violation(qpos)

    def _trip(self, reason: str) -> None:
        """The guard trips (``_cond`` held): hold the robot now, until cleared or a reset."""
        with self._cmd_came:
            self.guard_reason = reason
            self._cmd = None
            self._cmd_came.notify_all()
        self.bridge.hold()
        self.holding = True
        self.driving = False
        self.guard_trips += 1
        self.status = "degraded"
        self.reject(self.keys.state, f"guard: {reason}")
        self.log.error(
            "guard tripped: %s; holding the robot until `m3p2i estop --clear` or a reset", reason
        )

    @property
    def held_by(self) -> Literal["", "estop", "guard", "watchdog"]:
        """Why the robot is held now (``""``: it is driven)."""
        if self.estopped:
            return "estop"
        if self.guard_reason:
            return "guard"
        return "watchdog" if self.holding else ""

    def status_message(self) -> BridgeStatus:
        """The reply of ``bridge/status``."""
        return BridgeStatus(
            sim_time=self._sim_time, robot=self.keys.robot, episode=self._episode,
            driving=self.driving and not self.holding, held_by=self.held_by,
            estop_reason=self.estop_reason[:200] if self.estopped else "",
            guard=self.guard_reason[:400], clamped=self.clamped, dropped=self.dropped,
            guard_trips=self.guard_trips, held_ticks=self.held_ticks,
        )  # fmt: skip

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
            self.keys.liveliness_service("m3p2i"), self._on_controller_token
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
        with self._cond:
            self._cond.notify_all()
        with self._cmd_came:
            self._cmd_came.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        with self._cond:
            self.bridge.hold()

    # -- handlers -------------------------------------------------------------------
    def _on_command(self, cmd: Command) -> None:
        key = self.keys.cmd
        if cmd.robot != self.keys.robot:
            self.reject(key, f"command for robot {cmd.robot!r}")
            return
        try:
            ctrl = self.bridge.check_ctrl(cmd.ctrl)
        except FieldError as exc:
            self.reject(key, str(exc))
            return
        if self.limits is not None:
            lo, hi = self.limits
            clamped = np.clip(ctrl, lo, hi)
            if not np.array_equal(clamped, ctrl):
                self.clamped += 1
                if self.log_limit.due("clamped", self.clamped) is not None:
                    self.log.warning("clamped a command to the limits (%d so far)", self.clamped)
                cmd = cmd.model_copy(update={"ctrl": clamped})
        with self._cmd_came:
            if self.estopped or self.guard_reason:
                self.dropped += 1
                why = "emergency stop" if self.estopped else "the guard holds the robot"
                self.reject(key, f"{why}: commands are dropped", counter="dropped")
                return
            if cmd.episode != self._episode or self._episode == 0:
                why = f"command of episode {cmd.episode}, the bridge is in episode {self._episode}"
                self.reject(key, why, counter="dropped")
                return
            if cmd.for_sim_time > self._sim_time + SIM_TIME_TOLERANCE:
                self.reject(key, f"command for t={cmd.for_sim_time:.3f} s, ahead of the "
                            f"bridge's clock (t={self._sim_time:.3f} s)")  # fmt: skip
                return
            held = self._cmd
            if (
                held is not None
                and held.episode == cmd.episode
                and cmd.for_sim_time <= held.for_sim_time + SIM_TIME_TOLERANCE
            ):
                why = (
                    f"command for t={cmd.for_sim_time:.3f} s, not newer than the one held "
                    f"(t={held.for_sim_time:.3f} s)"
                )
                self.reject(key, why, counter="dropped")
                return
            self._cmd = cmd
            self._cmd_received = time.monotonic()
            self._cmd_came.notify_all()

    def _on_disturbance(self, disturbance: Disturbance) -> Ack:
        """Apply ``disturbance``; the Ack says so, or why not (the robot's reason)."""
        key = self.keys.bridge_disturbance
        if disturbance.robot != self.keys.robot:
            why = f"robot: this bridge is {self.keys.robot!r}'s, not {disturbance.robot!r}'s"
            self.reject(key, why)
            return Ack(ok=False, error=why)
        with self._cond:
            if self._episode == 0:
                self.reject(key, "no episode yet")
                return Ack(ok=False, error="episode: no episode yet")
            try:
                self.bridge.apply_disturbance(disturbance)
            except FieldError as exc:
                self.reject(key, str(exc))
                return Ack(ok=False, error=str(exc))
            self.disturbances += 1
            applied = disturbance.model_copy(update={"sim_time": self._sim_time})
        assert self._applied_pub is not None
        self._applied_pub.put(applied.model_copy(update={"seq": self._applied_pub.next_seq()}))
        self.log.info("applied %s on %s", disturbance.kind, disturbance.target)
        return Ack(ok=True)

    def _on_controller_token(self, key: str, alive: bool) -> None:
        """A controller's token came or went; with none left, hold now (do not wait for
        the command watchdog): the controller that drove the robot is gone."""
        with self._cmd_came:
            if alive:
                self._controllers.add(key)
                return
            self._controllers.discard(key)
            if self._controllers:
                return
            self._cmd = None  # the clock thread holds at its next tick
            self._cmd_came.notify_all()
        self.log.warning("no controller is alive (%s went): holding the robot", key)

    def _on_estop(self, request: Estop) -> Ack:
        """Engage or clear the emergency stop: engaged, the robot is held at once (and
        the clock thread holds it at every tick); cleared, the guard's hold goes too."""
        if request.robot != self.keys.robot:
            why = f"robot: this bridge is {self.keys.robot!r}'s, not {request.robot!r}'s"
            self.reject(self.keys.bridge_estop, why)
            return Ack(ok=False, error=why)
        with self._cond:
            with self._cmd_came:
                self.estopped = request.engage
                self._cmd = None
                guard = self.guard_reason
                if not request.engage:
                    self.guard_reason = ""
                self._cmd_came.notify_all()
            if request.engage:
                self.estop_reason = request.reason or "no reason given"
                self.bridge.hold()
                self.holding = True
                self.driving = False
                self.status = "degraded"
            else:
                self.status = "ok"
            self._cond.notify_all()
        if request.engage:
            self.log.warning("emergency stop engaged: %s", self.estop_reason)
        else:
            self.log.warning("emergency stop cleared: %s", request.reason or "no reason given")
            if guard:
                self.log.warning("guard cleared (it had tripped: %s)", guard)
        return Ack(ok=True)

    def _on_status(self, request: InfoRequest) -> BridgeStatus:
        with self._cond:
            return self.status_message()

    def _on_reset(self, request: ResetRequest) -> ResetReply:
        with self._cond:
            try:
                episode = self.bridge.reset(request)
            except FieldError as exc:
                self.log.warning("reset refused: %s", exc)
                return ResetReply(ok=False, error=str(exc), episode=self._episode)
            except Exception as exc:
                self.log.exception("reset failed")
                return ResetReply(
                    ok=False, error=f"{type(exc).__name__}: {exc}", episode=self._episode
                )
            with self._cmd_came:
                self._episode = episode
                self._cmd = None
                guard, self.guard_reason = self.guard_reason, ""  # checked again next tick
                self._cmd_came.notify_all()
            if guard and not self.estopped:
                self.status = "ok"
            self._applied = None
            self.command_latency = None
            self.holding = True
            self._cond.notify_all()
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
        """Publish the current State (lock held); return its sim time."""
        assert self._state_pub is not None
        qpos, qvel, extras, sim_time = self.bridge.read_state()
        qpos, qvel = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
        if not self.guard_reason:
            problem = self._reading_problem(qpos, qvel)
            if problem is not None:
                self._trip(problem)  # held before the State that shows it goes out
        self._sim_time = sim_time  # before the State is out: its command may come at once
        state = State(
            seq=self._state_pub.next_seq(),
            sim_time=sim_time,
            robot=self.keys.robot,
            scenario=self.bridge.scenario,
            episode=self._episode,
            qpos=qpos,
            qvel=qvel,
            extras={k: np.asarray(v, dtype=np.float64) for k, v in extras.items()},
            command_latency=self.command_latency,
        )
        self._state_pub.put(state)
        self.published += 1
        # the paced stream: every State in lock-step, else the first of each control period
        period = (self._episode, int(sim_time / self.config.control_period + 1e-6))
        if self.config.clock == "lockstep" or period != self._paced_at:
            assert self._paced_pub is not None
            self._paced_pub.put(state)
            self._paced_at = period
        return sim_time

    def _realtime_loop(self) -> None:
        period = 1.0 / self.config.state_rate
        timeout = self.config.command_timeout
        next_tick = time.monotonic()
        while not self.stop_event.is_set():
            with self._cond:
                if self._episode == 0:
                    self._cond.wait(0.1)
                    next_tick = time.monotonic()
                    continue
                with self._cmd_came:
                    cmd, received = self._cmd, self._cmd_received
                    stopped = self.estopped or bool(self.guard_reason)
                fresh = cmd is not None and time.monotonic() - received <= timeout
                if fresh and cmd is not None and not stopped:
                    if cmd is not self._applied:
                        self._applied = cmd
                        self.command_latency = max(self._sim_time - cmd.for_sim_time, 0.0)
                    self.bridge.apply_command(cmd.ctrl)
                    if self.holding:
                        self.log.info("commands fresh again: driving")
                    self.holding = False
                    self.driving = True
                else:
                    self.bridge.hold()
                    if not self.holding and not stopped:
                        self.log.warning("no command for %.3f s: holding the robot", timeout)
                    self.holding = True
                    self.driving = False
                    self.held_ticks += 1
                if self.bridge.simulated:
                    self.bridge.advance(period)
                self._publish_state()
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < -period:  # fell behind (slow machine): do not try to catch up
                next_tick = time.monotonic()
            elif delay > 0:
                self.stop_event.wait(delay)

    def _matching(self, episode: int, sim_time: float) -> Command | None:
        """The stored command if it is for ``episode`` at ``sim_time`` (``_cmd_came`` held)."""
        cmd = self._cmd
        if (
            cmd is not None
            and cmd.episode == episode
            and abs(cmd.for_sim_time - sim_time) <= SIM_TIME_TOLERANCE
        ):
            return cmd
        return None

    def _await_command(self, episode: int, sim_time: float) -> Command | None:
        """Wait up to ``lockstep_wait`` s for the command of (``episode``, ``sim_time``).

        ``None`` on timeout, stop or a reset (the world's lock is not held meanwhile).
        """
        deadline = time.monotonic() + self.config.lockstep_wait
        with self._cmd_came:
            while True:
                cmd = self._matching(episode, sim_time)
                if cmd is not None or self.stop_event.is_set() or self._episode != episode:
                    return cmd
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cmd_came.wait(min(remaining, 0.1))

    def _lockstep_loop(self) -> None:
        cfg = self.config
        while not self.stop_event.is_set():
            with self._cond:
                if self._episode == 0:
                    self._cond.wait(0.1)
                    continue
                episode = self._episode
                sim_time = self._publish_state()
            cmd = self._await_command(episode, sim_time)
            with self._cond:
                if self.stop_event.is_set() or self._episode != episode:
                    continue
                if cmd is not None and (self.estopped or self.guard_reason):
                    cmd = None  # held: the State is republished until cleared
                if cmd is not None:
                    self.bridge.apply_command(cmd.ctrl)
                    self.bridge.advance(cfg.control_period)
                    with self._cmd_came:
                        if self._cmd is cmd:
                            self._cmd = None
                    self.holding = False
                    self.driving = True
                    self.steps += 1
                elif cfg.lockstep_on_timeout == "hold-step":
                    self.bridge.hold()
                    self.bridge.advance(cfg.control_period)
                    self.holding = True
                    self.timeout_steps += 1
                    self.log.warning("no command for t=%.3f s: held and stepped", sim_time)
                else:
                    self.republished += 1
                    if self.log_limit.due("republished", self.republished) is not None:
                        self.log.warning(
                            "no command for t=%.3f s within %.1f s: republishing (%d so far)",
                            sim_time,
                            cfg.lockstep_wait,
                            self.republished,
                        )
