"""What the bridge node decides, without transport: which Command it takes or refuses
(and clamps), what the robot does at each tick (driven by a command, or held and why),
the lock-step protocol (wait for the command of ``t``, republish, ``hold-step``), the
emergency stop's and the guard's holds and their clearing, the episode, and what
``bridge/status`` reports. The rules are in :mod:`.node`'s docstring. The node turns bus
callbacks into calls on :class:`BridgeLogic` and does to the robot what it answers; a
test drives it with calls and a fake clock (tests/services/test_bridge_logic.py).

What the robot does from sim time ``t`` is one method, :meth:`BridgeLogic.command_at`
(realtime) or :meth:`~BridgeLogic.lockstep_step` (lock-step, after
:meth:`~BridgeLogic.await_command`), each answering a :class:`Tick`.

Thread safety: every method may be called from any thread; the logic's state is under
one lock of its own, never held while it logs or waits for anything but a command. The
node calls the tick methods (:meth:`~BridgeLogic.command_at`,
:meth:`~BridgeLogic.lockstep_step`, :meth:`~BridgeLogic.used`,
:meth:`~BridgeLogic.reading`, :meth:`~BridgeLogic.reset`, :meth:`~BridgeLogic.estop`)
under its world lock, so that what the logic decided and what the robot did stay in
step; :meth:`~BridgeLogic.offer_command` and :meth:`~BridgeLogic.controller_token` come
on the transport's thread without it, so the command handler never waits for a world step.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ...core.scenario import FieldError
from ...core.types import Array
from ...schemas.messages import BridgeStatus, Command, Estop
from ..runtime.dispatch import LogLimit
from .base import RobotBridge
from .guard import GuardConfig

__all__ = [
    "SIM_TIME_TOLERANCE",
    "Apply",
    "BridgeLogic",
    "BridgeSettings",
    "Hold",
    "Refusal",
    "Tick",
    "command_limits",
    "guard_limits",
]

_log = logging.getLogger("m3p2i.bridge")

#: Two sim times closer than this are the same tick, s.
SIM_TIME_TOLERANCE = 1e-6


class Apply(enum.Enum):
    """What the clock thread does with the robot this tick (a :class:`Tick`'s)."""

    DRIVE = "drive"  # apply the tick's command: realtime until the next tick, lock-step one period
    HOLD = "hold"  # realtime: hold the robot still (zero velocity, suction off) until the next
    REPUBLISH = "republish"  # lock-step, no command in time: the same State again, no step
    HOLD_STEP = "hold-step"  # lock-step, no command in time: hold the robot and step one period
    PLAN_STEP = "plan-step"  # lock-step, no command in time: step one period on the last plan
    NEW_EPISODE = "new-episode"  # lock-step: a reset ended the wait: the new episode's first State


class Hold(enum.Enum):
    """Why the robot is held."""

    NONE_YET = "none-yet"  # no command since the reset (or since a hold was cleared)
    STALE = "stale"  # realtime: the newest command came more than command_timeout s ago
    NO_CONTROLLER = "no-controller"  # the last controller's liveliness token went
    LATE = "late"  # lock-step: no command for the State within lockstep_wait s
    PLAN_END = "plan-end"  # realtime: the sim time is past the newest command's plan
    ESTOP = "estop"  # the emergency stop, until cleared
    GUARD = "guard"  # the guard tripped, until cleared or a reset


@dataclass(frozen=True)
class Tick:
    """What the robot does from the tick's sim time: ``apply``, with ``command`` (DRIVE,
    PLAN_STEP; clamped to the limits) and ``row``, the row of its plan for the tick (None:
    its ``ctrl``), or because of ``held`` (every other but NEW_EPISODE)."""

    apply: Apply
    command: Command | None = None
    held: Hold | None = None
    row: int | None = None

    @property
    def ctrl(self) -> Array:
        """The command values to apply, (nu,) in the robot's actuator units: the plan's
        row for the tick, or the command's ``ctrl`` (DRIVE and PLAN_STEP only)."""
        cmd = self.command
        if cmd is None:
            raise ValueError(f"a {self.apply.value} tick has no command")
        if self.row is None or cmd.plan is None:
            return cmd.ctrl
        return cmd.plan[self.row]


@dataclass(frozen=True)
class Refusal:
    """An input refused: its stream (``cmd``; ``state``: a reading that tripped the guard;
    ``estop``), why, and the Health counter it goes to (``rejected``: invalid;
    ``dropped``: valid but of another episode, not newer, or while held)."""

    stream: Literal["cmd", "state", "estop"]
    reason: str
    counter: Literal["rejected", "dropped"] = "rejected"


@dataclass(frozen=True)
class BridgeSettings:
    """The node's options the logic reads (``BridgeConfig`` has their docs).

    Attributes:
        limits: the command limits ``(lo (nu,), hi (nu,))`` (:func:`command_limits`).
        guard: the guard, None when it checks nothing (:func:`guard_limits`).
        state_size: the robot's declared ``(nq, nv)`` (``RobotBridge.state_size``).
    """

    robot: str
    clock: Literal["realtime", "lockstep"] = "realtime"
    command_timeout: float = 0.2  # s of wall time
    control_period: float = 0.04  # s of sim time
    lockstep_wait: float = 2.0  # s of wall time
    lockstep_on_timeout: Literal["republish", "hold-step", "play-plan"] = "republish"
    limits: tuple[Array, Array] | None = None
    guard: GuardConfig | None = None
    state_size: tuple[int, int] | None = None


def command_limits(
    bridge: RobotBridge, ctrl_min: list[float] | None, ctrl_max: list[float] | None
) -> tuple[Array, Array] | None:
    """The command limits (nu,) x 2: ``ctrl_min`` / ``ctrl_max`` where given, else the
    robot's; None when neither has any. ValueError for a wrong number of limits."""
    robot = bridge.ctrl_limits()
    nu = bridge.nu
    lo = None if robot is None else np.asarray(robot[0], np.float64)
    hi = None if robot is None else np.asarray(robot[1], np.float64)
    if ctrl_min is not None:
        lo = np.asarray(ctrl_min, np.float64)
    if ctrl_max is not None:
        hi = np.asarray(ctrl_max, np.float64)
    if lo is None and hi is None:
        return None
    lo = np.full(nu, -np.inf) if lo is None else lo
    hi = np.full(nu, np.inf) if hi is None else hi
    if lo.shape != (nu,) or hi.shape != (nu,):
        raise ValueError(f"ctrl_min/ctrl_max: need {nu} limits, one per command channel")
    return lo, hi


def guard_limits(bridge: RobotBridge, guard: GuardConfig | None) -> GuardConfig | None:
    """The guard: ``guard`` if given, else the robot's (None when it checks nothing);
    ValueError when it checks a qpos entry the robot's declared state does not have."""
    guard = guard if guard is not None else bridge.guard_limits()
    if guard is None or guard.empty:
        return None
    if bridge.state_size is not None:
        guard.check_size(bridge.state_size[0])
    return guard


class BridgeLogic:
    """The bridge's decisions for one robot (see the module docstring).

    Args:
        settings: the node's options.
        check_ctrl: a command's values as a finite (nu,) vector, else FieldError
            (``RobotBridge.check_ctrl``).
        log: where holds, trips, clears and clamped commands are logged.
        clock: monotonic seconds of wall time (a command's arrival, the lock-step wait).

    Attributes (counters and flags, read them for monitoring or tests):
        holding: the robot is held (set at every realtime tick, by a lock-step step,
            a reset, the emergency stop and the guard); driving: the last tick drove it;
        steps: lock-step steps taken on a command; timeout_steps: ``hold-step``
            steps; plan_steps: ``play-plan`` steps on a plan's later rows;
            republished: lock-step re-sends of a State; held_ticks: realtime ticks
            spent holding; clamped: commands clamped to the limits; dropped: commands
            dropped while the emergency stop or the guard held the robot;
        estopped, estop_reason: the emergency stop and why; guard_reason: why the
            guard holds the robot ("" when it does not); guard_trips: times it tripped;
        command_latency: realtime: s of sim time from the newest applied command's
            ``for_sim_time`` to the tick that first applied it (``None`` before one,
            after a reset, in lock-step).
    """

    def __init__(
        self,
        settings: BridgeSettings,
        check_ctrl: Callable[[Array], Array],
        log: logging.Logger | logging.LoggerAdapter[Any] = _log,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self._check_ctrl = check_ctrl
        self.log = log
        self._clock = clock
        self._log_limit = LogLimit()  # a repeated warning: its first, then one a minute
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # a command stored or cleared, a reset
        self._episode = 0
        self._sim_time = 0.0  # of the newest reading: the world's time until the next step
        self._cmd: Command | None = None  # the newest command taken, until used or cleared
        self._received = 0.0  # clock s at which it came
        self._none = Hold.NONE_YET  # why there is none, when _cmd is None
        self._applied: Command | None = None  # the newest command applied (realtime)
        self._plan_start = 0.0  # sim s its plan is played from
        self._stepped: Command | None = None  # the last one stepped on (lock-step)
        self._paced_at: tuple[int, int] = (0, -1)  # (episode, control period) last paced
        self._controllers: set[str] = set()  # the live controllers' liveliness keys
        self.command_latency: float | None = None
        self.holding = True
        self.driving = False
        self.estopped = False
        self.estop_reason = ""
        self.guard_reason = ""
        self.guard_trips = 0
        self.steps = 0
        self.timeout_steps = 0
        self.plan_steps = 0
        self.republished = 0
        self.held_ticks = 0
        self.clamped = 0
        self.dropped = 0

    @property
    def episode(self) -> int:
        """Current episode id (0 before the first reset)."""
        return self._episode

    @property
    def sim_time(self) -> float:
        """The newest reading's sim time, s: the world's time until the next step."""
        return self._sim_time

    @property
    def held_by(self) -> Literal["", "estop", "guard", "watchdog"]:
        """Why the robot is held now, as ``bridge/status`` says it (``""``: it is driven;
        ``watchdog``: no command, or none fresh, or none in time)."""
        if self.estopped:
            return "estop"
        if self.guard_reason:
            return "guard"
        return "watchdog" if self.holding else ""

    def _stopped(self) -> Hold | None:
        """ESTOP or GUARD while either holds the robot (lock held), else None."""
        if self.estopped:
            return Hold.ESTOP
        return Hold.GUARD if self.guard_reason else None

    def _clear(self, why: Hold) -> None:
        """Forget the command (lock held): the robot is held for ``why`` until the next."""
        self._cmd = None
        self._none = why
        self._changed.notify_all()

    # -- inputs -----------------------------------------------------------------------
    def offer_command(self, cmd: Command) -> Refusal | None:
        """Take ``cmd`` (clamped to the limits) as the one to drive with, or refuse it:
        of another robot, the wrong shape or not finite, while held by the emergency
        stop or the guard, of another episode (or before the first), for a sim time
        ahead of the bridge's clock, or not newer than the one it holds."""
        s = self.settings
        if cmd.robot != s.robot:
            return Refusal("cmd", f"command for robot {cmd.robot!r}")
        try:
            ctrl = self._check_ctrl(cmd.ctrl)
        except FieldError as exc:
            return Refusal("cmd", str(exc))
        plan = cmd.plan
        if plan is not None and plan.shape[1:] != ctrl.shape:
            return Refusal("cmd", f"plan: rows of {plan.shape[1]}, the robot takes {ctrl.shape}")
        if s.limits is not None:
            clamped = np.clip(ctrl, *s.limits)
            plan_clamped = None if plan is None else np.clip(plan, *s.limits)
            if not np.array_equal(clamped, ctrl) or (
                plan is not None
                and plan_clamped is not None
                and not np.array_equal(plan_clamped, plan)
            ):
                with self._lock:
                    self.clamped += 1
                    n = self.clamped
                if self._log_limit.due("clamped", n) is not None:
                    self.log.warning("clamped a command to the limits (%d so far)", n)
                cmd = cmd.model_copy(update={"ctrl": clamped, "plan": plan_clamped})
        with self._lock:
            if self.estopped or self.guard_reason:
                self.dropped += 1
                why = "emergency stop" if self.estopped else "the guard holds the robot"
                return Refusal("cmd", f"{why}: commands are dropped", "dropped")
            episode = self._episode
            if cmd.episode != episode or episode == 0:
                why = f"command of episode {cmd.episode}, the bridge is in episode {episode}"
                return Refusal("cmd", why, "dropped")
            if cmd.for_sim_time > self._sim_time + SIM_TIME_TOLERANCE:
                return Refusal("cmd", f"command for t={cmd.for_sim_time:.3f} s, ahead of the "
                               f"bridge's clock (t={self._sim_time:.3f} s)")  # fmt: skip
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
                return Refusal("cmd", why, "dropped")
            self._cmd = cmd
            self._received = self._clock()
            self._changed.notify_all()
        return None

    def controller_token(self, key: str, alive: bool) -> None:
        """A controller's liveliness token came or went; with none left, the command is
        forgotten (the robot holds at the next tick, not after the command timeout): the
        controller that drove the robot is gone."""
        with self._lock:
            if alive:
                self._controllers.add(key)
                return
            self._controllers.discard(key)
            if self._controllers:
                return
            self._clear(Hold.NO_CONTROLLER)
        self.log.warning("no controller is alive (%s went): holding the robot", key)

    def estop(self, request: Estop) -> Refusal | None:
        """Engage the emergency stop (the node holds the robot at once; every tick holds it
        and commands are dropped until cleared) or clear it, and the guard's hold with it;
        refused for another robot."""
        robot = self.settings.robot
        if request.robot != robot:
            why = f"robot: this bridge is {robot!r}'s, not {request.robot!r}'s"
            return Refusal("estop", why)
        with self._lock:
            self.estopped = request.engage
            self._clear(Hold.NONE_YET)
            guard = self.guard_reason
            if request.engage:
                self.estop_reason = request.reason or "no reason given"
                self.holding = True
                self.driving = False
            else:
                self.guard_reason = ""
        if request.engage:
            self.log.warning("emergency stop engaged: %s", self.estop_reason)
        else:
            self.log.warning("emergency stop cleared: %s", request.reason or "no reason given")
            if guard:
                self.log.warning("guard cleared (it had tripped: %s)", guard)
        return None

    def reset(self, episode: int) -> str:
        """The robot was reset to episode ``episode``: commands of others are dropped from
        now, and the guard's hold goes (the next reading is checked again). Returns the
        reason of the guard's hold it cleared ("" if none)."""
        with self._lock:
            self._episode = episode
            self._clear(Hold.NONE_YET)
            guard, self.guard_reason = self.guard_reason, ""
            self._applied = None
            self._stepped = None
            self.command_latency = None
            self.holding = True
        return guard

    def reading(self, qpos: Array, qvel: Array, sim_time: float) -> Refusal | None:
        """A reading of the robot, before its State goes out: its sim time becomes the
        bridge's clock, and unless the guard holds the robot already, a reading of the
        wrong size or outside the guard's limits trips it: the robot is held until
        cleared or a reset. Returns the trip (the node holds the robot now), else None."""
        s = self.settings
        with self._lock:
            problem = None
            if not self.guard_reason:
                size = s.state_size
                if size is not None and (qpos.shape != (size[0],) or qvel.shape != (size[1],)):
                    problem = (
                        f"the robot's reading has qpos {qpos.shape} and qvel {qvel.shape}, "
                        f"not ({size[0]},) and ({size[1]},)"
                    )
                elif s.guard is not None:
                    problem = s.guard.violation(qpos)
            if problem is not None:
                self.guard_reason = problem
                self._clear(Hold.NONE_YET)
                self.holding = True
                self.driving = False
                self.guard_trips += 1
            self._sim_time = sim_time  # before the State is out: its command may come at once
        if problem is None:
            return None
        self.log.error(
            "guard tripped: %s; holding the robot until `m3p2i estop --clear` or a reset", problem
        )
        return Refusal("state", f"guard: {problem}")

    def paced(self, sim_time: float) -> bool:
        """Whether the State of ``sim_time`` goes on the paced stream too: every one in
        lock-step, else the first of each control period of the episode."""
        s = self.settings
        with self._lock:
            period = (self._episode, int(sim_time / s.control_period + 1e-6))
            if s.clock == "lockstep" or period != self._paced_at:
                self._paced_at = period
                return True
        return False

    # -- the ticks --------------------------------------------------------------------
    def command_at(self, now: float, sim_time: float) -> Tick:
        """Realtime: what the robot does from sim time ``sim_time`` (s; the world's now)
        until the next tick, at ``now`` (the clock's s): DRIVE with the newest command
        while it is fresh (received at most ``command_timeout`` s ago) and neither the
        emergency stop nor the guard holds the robot, else HOLD and why. A command with a
        plan drives with the plan's row for ``sim_time``, counted from the tick that first
        applied it (``Command.plan_start_at``), and holds past its last row."""
        timeout = self.settings.command_timeout
        with self._lock:
            cmd = self._cmd
            stopped = self._stopped()
            was_holding = self.holding
            fresh = cmd is not None and now - self._received <= timeout and stopped is None
            if fresh and cmd is not None and cmd is not self._applied:
                self._applied = cmd
                self._plan_start = cmd.plan_start_at(sim_time)
                self.command_latency = max(sim_time - cmd.for_sim_time, 0.0)
            row = None
            if cmd is not None and cmd is self._applied:
                row = cmd.plan_row(sim_time, self._plan_start)
            if fresh and cmd is not None and (cmd.plan is None or row is not None):
                self.holding = False
                self.driving = True
                tick = Tick(Apply.DRIVE, cmd, row=row)
            else:
                held = stopped or (
                    self._none if cmd is None else Hold.STALE if not fresh else Hold.PLAN_END
                )
                self.holding = True
                self.driving = False
                self.held_ticks += 1
                tick = Tick(Apply.HOLD, held=held)
        if tick.apply is Apply.DRIVE and was_holding:
            self.log.info("commands fresh again: driving")
        elif tick.apply is Apply.HOLD and not was_holding and stopped is None:
            self.log.warning("no command for %.3f s: holding the robot", timeout)
        return tick

    def _matching(self, episode: int, sim_time: float) -> Command | None:
        """The command if it is for ``episode`` at ``sim_time`` (lock held)."""
        cmd = self._cmd
        if (
            cmd is not None
            and cmd.episode == episode
            and abs(cmd.for_sim_time - sim_time) <= SIM_TIME_TOLERANCE
        ):
            return cmd
        return None

    def await_command(
        self, episode: int, sim_time: float, stop: threading.Event | None = None
    ) -> Command | None:
        """Lock-step: wait up to ``lockstep_wait`` s (the clock's) for the command of
        (``episode``, ``sim_time``); None on timeout, ``stop`` or a reset."""
        deadline = self._clock() + self.settings.lockstep_wait
        with self._changed:
            while True:
                cmd = self._matching(episode, sim_time)
                if cmd is not None or (stop is not None and stop.is_set()):
                    return cmd
                if self._episode != episode:
                    return None
                remaining = deadline - self._clock()
                if remaining <= 0:
                    return None
                self._changed.wait(min(remaining, 0.1))

    def lockstep_step(self, episode: int, sim_time: float, cmd: Command | None) -> Tick:
        """Lock-step: what the robot does after the wait for the command of (``episode``,
        ``sim_time``) gave ``cmd``: NEW_EPISODE after a reset; DRIVE with ``cmd`` for
        one control period unless the emergency stop or the guard holds the robot; else
        REPUBLISH the State, or with ``lockstep_on_timeout = "hold-step"`` HOLD_STEP, or with
        ``"play-plan"`` PLAN_STEP on the plan of the command stepped on last while it has a
        row for ``sim_time`` (HOLD_STEP past its end)."""
        s = self.settings
        with self._lock:
            if self._episode != episode:
                return Tick(Apply.NEW_EPISODE)
            stopped = self._stopped()
            if cmd is not None and stopped is None:
                self.holding = False
                self.driving = True
                self.steps += 1
                self._stepped = cmd
                self._plan_start = cmd.plan_start_at(sim_time)
                return Tick(Apply.DRIVE, cmd, row=cmd.plan_row(sim_time, self._plan_start))
            held = stopped or Hold.LATE
            last = self._stepped
            row = None if last is None else last.plan_row(sim_time, self._plan_start)
            if s.lockstep_on_timeout == "play-plan" and stopped is None and row is not None:
                self.holding = False
                self.driving = True
                self.plan_steps += 1
                return Tick(Apply.PLAN_STEP, last, row=row)
            if s.lockstep_on_timeout in ("hold-step", "play-plan"):
                self.holding = True
                self.timeout_steps += 1
                tick = Tick(Apply.HOLD_STEP, held=held)
            else:
                self.republished += 1
                tick = Tick(Apply.REPUBLISH, held=held)
            n = self.republished
        if tick.apply is Apply.HOLD_STEP:
            self.log.warning("no command for t=%.3f s: held and stepped", sim_time)
        elif self._log_limit.due("republished", n) is not None:
            self.log.warning(
                "no command for t=%.3f s within %.1f s: republishing (%d so far)",
                sim_time, s.lockstep_wait, n,
            )  # fmt: skip
        return tick

    def used(self, tick: Tick) -> None:
        """Lock-step: the world stepped one period on the tick's command: it is used up
        (until then a replay of it is dropped as not newer)."""
        with self._lock:
            if tick.command is not None and self._cmd is tick.command:
                self._cmd = None

    def wake(self) -> None:
        """End a wait for a command early (the node stops)."""
        with self._changed:
            self._changed.notify_all()

    # -- what it reports ----------------------------------------------------------------
    def status(self) -> BridgeStatus:
        """The reply of ``bridge/status``."""
        with self._lock:
            return BridgeStatus(
                sim_time=self._sim_time, robot=self.settings.robot, episode=self._episode,
                driving=self.driving and not self.holding, held_by=self.held_by,
                estop_reason=self.estop_reason[:200] if self.estopped else "",
                guard=self.guard_reason[:400], clamped=self.clamped, dropped=self.dropped,
                guard_trips=self.guard_trips, held_ticks=self.held_ticks,
            )  # fmt: skip
