"""What the controller service decides, without transport: which State and Plan it takes
or drops, what it answers a State with, when a config change applies and the latency
it predicts (the rules are in docs/nodes.md, "The controller"). The node turns bus callbacks
into calls on :class:`ControlLogic` and sends what it answers; a test drives it with
States and Plans directly (tests/services/test_control_logic.py).

Thread safety: :meth:`ControlLogic.offer_state`, :meth:`~ControlLogic.offer_plan`,
:meth:`~ControlLogic.offer_config` and :meth:`~ControlLogic.snapshot` may be called from
any thread (the transport's); :meth:`~ControlLogic.take` and
:meth:`~ControlLogic.answer` from one control thread.
"""

from __future__ import annotations

import copy
import enum
import logging
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import mujoco
import numpy as np

from ...core.m3p2i.controller import M3P2I, IterationReport
from ...core.m3p2i.rollout import advance_state
from ...core.scenario import BoundSkills, Scenario, state_problem
from ...core.types import Array, CostSpec
from ...schemas.messages import Plan, PlanAlternative, State
from ..runtime.dispatch import LogLimit
from ..runtime.order import StreamOrder
from .inspect import Capture, IterationRecord
from .pool import WorkerPool
from .tuning import HORIZON_FACTOR, Limits, check_change

__all__ = [
    "Answer",
    "ControlLogic",
    "ControlSettings",
    "PlanRefusedError",
    "Refusal",
    "Reply",
    "Snapshot",
    "scenario_spec",
]

_log = logging.getLogger("m3p2i.control")


def scenario_spec(scenario: Scenario) -> dict[str, Any]:
    """``{"name", "config"}`` a worker rebuilds ``scenario`` from ({} = default config)."""
    cfg = scenario.cfg
    config = {} if cfg == type(cfg).model_validate({}) else cfg.model_dump(mode="json")
    return {"name": scenario.name, "config": config}


def _for(plan: Plan | None, state: State) -> bool:
    """Whether ``plan`` is of ``state``'s episode."""
    return plan is not None and plan.episode == state.episode


class PlanRefusedError(ValueError):
    """A plan the controller cannot carry out (the message says why)."""


class Answer(enum.Enum):
    """What a taken State came to."""

    REPEAT = "repeat"  # answered already (same episode and sim time): the same command again
    WAIT = "wait"  # no plan of its episode yet: no command, kept until its plan comes
    ZERO = "zero"  # no plan of its episode yet, idle_command "zero": a zero command
    HOLD = "hold"  # an idle plan (idle_success, idle_fail): the scenario's hold command
    ITERATE = "iterate"  # a plan with actions: one M3P2I iteration and its command


@dataclass(frozen=True)
class Reply:
    """What the controller sends for a State: ``ctrl`` (nu,) to apply now and, after an
    iteration, the blended sequence it evaluated, ``plan`` (H, nu), row k for the sim time
    ``plan_start + k plan_step`` (s; row 0 is ``ctrl``, ``plan_start`` the State's sim
    time or, predicting the latency, that much later), so that a bridge plays its later
    rows when no newer command has come; the three None for a zero or hold command."""

    ctrl: Array
    plan: Array | None = None
    plan_start: float | None = None
    plan_step: float | None = None


@dataclass(frozen=True)
class Refusal:
    """An input refused: its stream (``state``, ``plan`` or ``config``), why, and the
    Health counter it goes to (``rejected``: invalid; ``dropped``: valid but stale or of
    another episode)."""

    stream: Literal["state", "plan", "config"]
    reason: str
    counter: Literal["rejected", "dropped"] = "rejected"


@dataclass(frozen=True)
class ControlSettings:
    """The node's options the logic reads (``ControllerOptions`` has their docs)."""

    robot: str
    pace: Literal["realtime", "lockstep"] = "realtime"
    iterate: Literal["period", "state"] = "period"
    idle_command: Literal["none", "zero"] = "none"
    seed: int = 0
    predict_latency: bool | None = None
    latency_window: int = 5
    plan_sync: bool = False
    plan_sync_wait: float = 2.0  # s of wall time
    max_plan_samples: int | None = None


@dataclass
class Snapshot:
    """The latest iteration: what ``controller/state`` reports."""

    episode: int
    alternatives: list[PlanAlternative]
    report: IterationReport | None
    timings: dict[str, float]  # ms
    rate_hz: float
    sim_time: float
    record: IterationRecord | None = None


class ControlLogic:
    """The controller's decisions for one robot (see the module docstring).

    Args:
        scenario: the scenario bundle.
        settings: the node's options.
        new_pool: makes the rollout pool for a scenario (again after a config change).
        send: sends a command (nu,) answering a State; called where the command is
            ready, before the iteration's bookkeeping.
        refuse: counts and logs a refused input.
        log: where the resets, failed iterations and config changes are logged.
        clock: monotonic seconds (the arrival times, the pacing, the latency).

    The pool is made by :meth:`open` (the node's start), released by :meth:`close`.
    """

    def __init__(
        self,
        scenario: Scenario,
        settings: ControlSettings,
        new_pool: Callable[[Scenario], WorkerPool],
        send: Callable[[State, Reply], None],
        refuse: Callable[[Refusal], None],
        log: logging.Logger | logging.LoggerAdapter[Any] = _log,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = s = settings
        self.scenario = scenario
        self.ccfg = scenario.cfg.controller
        self.control_period = float(scenario.cfg.control_period)  # s
        self._new_pool = new_pool
        self._send = send
        self._refuse = refuse
        self.log = log
        self._log_limit = LogLimit()  # a repeated warning: its first, then one a minute
        self._clock = clock
        self.controller = M3P2I(self.ccfg, seed=s.seed)
        self.spec = scenario_spec(scenario)
        self._pool: WorkerPool | None = None
        predict = scenario.predict_latency if s.predict_latency is None else s.predict_latency
        self.predict = predict and s.pace == "realtime"
        self._latencies: deque[float] = deque(maxlen=s.latency_window)  # s
        self._last_ctrl: Array | None = None
        # a private copy of the rollout model (the prediction changes its timestep)
        self._predict_model = self._predict_copy(scenario)
        self.max_plan_samples = s.max_plan_samples or 4 * self.ccfg.samples_per_alternative
        # the inputs, under _lock (they come on transport threads)
        self._lock = threading.Lock()
        self._plan_came = threading.Condition(self._lock)
        self._latest: State | None = None  # the newest State not taken yet
        self._latest_at = 0.0  # clock s at which it arrived
        self._taken_at = 0.0  # ... and the State being answered
        self._unanswered: State | None = None  # a State kept until its episode's plan
        self._plan: Plan | None = None  # the newest plan of the States' episode
        self._next_plan: Plan | None = None  # a plan of the episode after it, if one came first
        self._good: Plan | None = None  # the newest plan checked and found usable
        self._checked: Plan | None = None  # the plan checked last (usable or not)
        self._state_episode: int | None = None  # the episode of the newest State
        self._states = StreamOrder()  # stale States are dropped
        self._plans = StreamOrder()  # and stale Plans of the episode
        # the control thread's own
        self._episode: int | None = None  # the episode the controller's means are of
        self._answered: tuple[int, float, Reply] | None = None  # (episode, sim time, sent)
        self._bound_keys: tuple[str, ...] = ()
        self._bound: BoundSkills | None = None
        self._sampled: list[PlanAlternative] = []
        self.next_due = 0.0  # clock s before which a realtime iteration does not start
        self.last_iter_at: float | None = None  # perf_counter s of the last iteration
        self._rate_hz = 0.0
        self._snapshot = Snapshot(0, [], None, {}, 0.0, 0.0)
        self.iterations = 0
        self.resets = 0
        self.skipped = 0
        self.sync_timeouts = 0
        self.duplicates = 0
        self.refused_plans = 0
        # run-time config changes (controller/config, tuning.py): the newest accepted
        # bundle waits for the next iteration
        self.limits = Limits(
            self.max_plan_samples,
            HORIZON_FACTOR * round(self.ccfg.horizon * self.ccfg.dt
                                   / float(scenario.rollout_model.opt.timestep)),
        )  # fmt: skip
        self._config_lock = threading.Lock()
        self._pending: Scenario | None = None
        self._accepted = 0  # config versions accepted ...
        self._applied = 0  # ... and applied
        self._changes: dict[str, Any] = {}  # {dotted field: value} accepted so far
        self._applied_changes: dict[str, Any] = {}

    @property
    def pool(self) -> WorkerPool:
        """The rollout pool (after :meth:`open`)."""
        if self._pool is None:
            raise RuntimeError("ControlLogic.open() makes the pool")
        return self._pool

    def open(self) -> None:
        """Make the rollout pool."""
        if self._pool is None:
            self._pool = self._new_pool(self.scenario)

    def close(self) -> None:
        """Release the pool."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def _predict_copy(self, scenario: Scenario) -> tuple[mujoco.MjModel, mujoco.MjData] | None:
        if not self.predict:
            return None
        model = copy.deepcopy(scenario.rollout_model)
        return model, mujoco.MjData(model)

    # -- inputs (any thread) ---------------------------------------------------------
    def offer_state(self, state: State) -> Refusal | None:
        """Take ``state`` as the newest (it replaces one not yet taken), or refuse it."""
        problem = state_problem(self.scenario, state)
        if state.robot != self.settings.robot:
            problem = f"a State of robot {state.robot!r}"
        if problem is not None:
            return Refusal("state", problem)
        with self._lock:
            why = self._states.stale(state.episode, state.sim_time, state.wall_time)
            if why is not None:
                return Refusal("state", f"a State of {why}", "dropped")
            if state.episode != self._state_episode:
                self._state_episode = state.episode
                if _for(self._next_plan, state):
                    self._plan, self._next_plan = self._next_plan, None
                    self._plan_came.notify_all()
            self._latest = state
            self._latest_at = self._clock()
            self._unanswered = None
        return None

    def offer_plan(self, plan: Plan) -> tuple[Refusal | None, bool]:
        """Keep a plan of the newest State's episode (or of the next, until its first State
        comes); one of any other episode is refused: the episode is the bridge's, so a
        plan of a stale or made-up episode cannot take the controller. Returns the
        refusal, if any, and whether a kept State now has its plan (to be taken)."""
        if plan.robot != self.settings.robot:
            return Refusal("plan", f"a plan of robot {plan.robot!r}"), False
        with self._lock:
            episode = self._state_episode
            if episode is not None and plan.episode != episode:
                if plan.episode == episode + 1:
                    self._next_plan = plan
                    return None, False
                why = f"plan of episode {plan.episode}, the States are of episode {episode}"
                return Refusal("plan", why, "dropped"), False
            stale = self._plans.stale(plan.episode, plan.sim_time, plan.wall_time)
            if stale is not None:  # replayed, or overtaken by a newer plan
                return Refusal("plan", f"a plan of {stale}", "dropped"), False
            self._plan = plan
            self._plan_came.notify_all()
            held = self._unanswered
            if held is None or self._latest is not None or not _for(plan, held):
                return None, False
            self._unanswered = None
            self._latest = held
        return None, True

    def offer_config(self, values: dict[str, Any]) -> tuple[Scenario, int, dict[str, Any]]:
        """Check a config change (tuning.py) and keep it for the next iteration (none
        with empty ``values``): the bundle it makes, the version and the changes so far.
        Raises FieldError for a refused change, which leaves everything as it was."""
        with self._config_lock:
            base = self._pending or self.scenario
            version, changes = self._accepted, dict(self._changes)
        with self._lock:
            good = self._good
        plan = [CostSpec(a.action, dict(a.params)) for a in good.alternatives] if good else []
        new = check_change(base, values, plan, self.limits)
        if values:
            with self._config_lock:
                self._pending = new
                self._accepted += 1
                self._changes.update(values)
                version, changes = self._accepted, dict(self._changes)
        return new, version, changes

    def config_base(self) -> Scenario:
        """The bundle a config change would start from (the pending one, if any)."""
        with self._config_lock:
            return self._pending or self.scenario

    def accepted_config(self) -> tuple[int, dict[str, Any]]:
        """The newest config version accepted and its changes (applied or pending)."""
        with self._config_lock:
            return self._accepted, dict(self._changes)

    def applied_config(self) -> tuple[int, dict[str, Any]]:
        """The config version applied and its changes."""
        with self._config_lock:
            return self._applied, dict(self._applied_changes)

    def snapshot(self) -> Snapshot:
        """The latest iteration's figures."""
        with self._lock:
            return self._snapshot

    # -- the control thread ----------------------------------------------------------
    def take(self) -> State | None:
        """The newest State not taken yet, or None."""
        with self._lock:
            state, self._latest = self._latest, None
            self._taken_at = self._latest_at
            return state

    def answer(self, state: State, stop: threading.Event | None = None) -> Answer:
        """Answer a taken State: the command sent (through ``send``) or none, by the
        rules in docs/nodes.md. An iteration that raises is counted
        (``skipped``), logged and answered with no command."""
        pause = self.control_period if self.settings.iterate == "period" else 0.0
        self.next_due = self._clock() + pause
        answered = self._answered
        if (
            answered is not None
            and answered[0] == state.episode
            and abs(answered[1] - state.sim_time) < 1e-9
        ):
            # the same State again (a lock-step bridge re-sends it while it waits):
            # the same command again, not a second iteration that would move the means
            self.duplicates += 1
            self._reply(state, answered[2])
            return Answer.REPEAT
        if self.settings.plan_sync:
            self._await_plan(state, stop)
        try:
            return self.iterate(state)
        except Exception as exc:
            self.skipped += 1
            if self._log_limit.due("skipped", self.skipped) is not None:
                self.log.exception(
                    "iteration at sim time %.3f failed (%d so far): %s",
                    state.sim_time, self.skipped, exc,
                )  # fmt: skip
            return Answer.WAIT

    def _reply(self, state: State, reply: Reply) -> None:
        self._answered = (state.episode, state.sim_time, reply)
        self._send(state, reply)

    def _await_plan(self, state: State, stop: threading.Event | None) -> None:
        """``plan_sync``: wait for a plan made at ``state``'s sim time (or a later episode)."""
        deadline = self._clock() + self.settings.plan_sync_wait
        with self._plan_came:
            while stop is None or not stop.is_set():
                p = self._plan
                if (
                    p is not None
                    and p.episode == state.episode
                    and (p.sim_time >= state.sim_time - 1e-6)
                ):
                    return
                if self._state_episode != state.episode:
                    return  # a newer episode's State came: this one is moot
                remaining = deadline - self._clock()
                if remaining <= 0:
                    self.sync_timeouts += 1
                    if self._log_limit.due("sync", self.sync_timeouts) is not None:
                        self.log.warning(
                            "no plan for t=%.3f s within %.2f s: using the last (%d so far)",
                            state.sim_time, self.settings.plan_sync_wait, self.sync_timeouts,
                        )  # fmt: skip
                    return
                self._plan_came.wait(min(remaining, 0.1))

    def _ahead(self) -> float:
        """How far ahead (s) to predict the State: the median latency of the last
        iterations in realtime with ``predict_latency``, else 0."""
        if not self._latencies:
            return 0.0
        return float(statistics.median(self._latencies))

    def skills(
        self, alternatives: Sequence[PlanAlternative]
    ) -> tuple[BoundSkills, dict[str, CostSpec], list[PlanAlternative]]:
        """The bound skills of the alternatives the controller samples for the plan's
        (``scenario.sampled``: pick-place adds a fine-noise copy to a single
        alternative), their specs by key, and those alternatives as the
        ``controller/state`` reply lists them (one per weight share).

        Raises :class:`PlanRefusedError` for a plan the scenario cannot carry out:
        an action or parameter its plan interface does not know, two alternatives
        that are the same, or more samples than ``max_plan_samples``.
        """
        specs = self.scenario.sampled([CostSpec(a.action, dict(a.params)) for a in alternatives])
        keys = tuple(s.key for s in specs)
        if keys != self._bound_keys or self._bound is None:
            if len(set(keys)) != len(keys):
                raise PlanRefusedError(f"alternatives repeat: {list(keys)}")
            try:
                bound = self.scenario.skills(specs)
                total = sum(self.controller.samples_of(a) for a in bound.alternatives)
            except (KeyError, ValueError, TypeError) as exc:
                raise PlanRefusedError(f"the scenario cannot carry it out: {exc}") from None
            if total > self.max_plan_samples:
                raise PlanRefusedError(
                    f"{len(specs)} alternatives take {total} samples per iteration, more "
                    f"than max_plan_samples = {self.max_plan_samples}"
                )
            self._bound = bound
            self._bound_keys = keys
            cost = {a.action: a.cost for a in alternatives}
            self._sampled = [
                PlanAlternative(action=s.action, params=dict(s.params), cost=cost[s.action])
                for s in specs
            ]
        return self._bound, {s.key: s for s in specs}, self._sampled

    def _plan_for(self, state: State) -> Plan | None:
        """The plan to drive ``state`` with: the newest plan of its episode once checked
        (a refused one is counted and the last good plan of the episode stays), or None."""
        with self._lock:
            plan = self._plan
            good = self._good if _for(self._good, state) else None
        if plan is None or not _for(plan, state):
            return good
        if plan is self._checked:
            return plan if plan is good else good
        self._checked = plan
        if plan.status == "action":
            try:
                self.skills(list(plan.alternatives))
            except PlanRefusedError as exc:
                self.refused_plans += 1
                self._refuse(Refusal("plan", f"plan of t={plan.sim_time:.2f} s refused: {exc}"))
                return good
        with self._lock:
            self._good = plan
        return plan

    def iterate(self, state: State) -> Answer:
        """Answer ``state`` by its plan: wait, a zero or hold command, or one iteration."""
        if self._pending is not None:
            self._apply_config()
        if self._episode != state.episode:
            if self._episode is not None:
                self.log.info("episode %d -> %d: controller reset", self._episode, state.episode)
                self.resets += 1
            self.controller.reset()
            self._last_ctrl = None
            self._episode = state.episode
        plan = self._plan_for(state)
        if plan is None:
            if self.settings.idle_command == "none":
                with self._lock:
                    if self._latest is None:
                        self._unanswered = state  # answered when its plan arrives
                return Answer.WAIT
            zero = np.zeros(self.ccfg.nu)
            self._reply(state, Reply(zero))
            self._last_ctrl = zero
            return Answer.ZERO
        if plan.status != "action":
            # the planner has nothing to do (idle_success, idle_fail): hold the robot, so
            # that a lock-step bridge goes on and the planner sees what happens next
            hold = self.scenario.hold_command(self._last_ctrl)
            self._reply(state, Reply(hold))
            self._last_ctrl = hold
            return Answer.HOLD
        self._step(state, plan)
        return Answer.ITERATE

    def _step(self, state: State, plan: Plan) -> None:
        t0 = time.perf_counter()
        bound, specs, sampled = self.skills(list(plan.alternatives))
        state0 = self.scenario.rollout_state(state.qpos, state.qvel, state.sim_time)
        env = self.scenario.env(state.extras, state.sim_time)
        ahead = 0.0
        if (
            self._predict_model is not None
            and self._last_ctrl is not None
            and (ahead := self._ahead()) > 0
        ):
            m, d = self._predict_model
            state0 = advance_state(m, d, state0, self._last_ctrl, ahead)
            env = env.ahead(ahead)
        start = state.sim_time + ahead
        self.controller.plan_from(start, self.control_period)  # the warm start moves with it
        self.pool.bind(state0, env, bound.costs, specs, self.spec)
        capture = Capture(self.pool)  # keeps the samples and costs (no copy) for detail queries
        result = self.controller.step(bound.alternatives, capture)
        command = result.command
        if np.all(np.isfinite(command)):
            reply = Reply(command, result.plan, start, self.control_period)
        else:
            self.log.error("non-finite command %s replaced by zeros", command)
            command = np.zeros(self.ccfg.nu)
            reply = Reply(command)
        self._reply(state, reply)
        self._last_ctrl = command
        if self.predict:
            latency = state.command_latency
            if latency is None:  # the bridge does not report it: our own part of it
                latency = self._clock() - self._taken_at
            self._latencies.append(min(max(latency, 0.0), 2 * self.control_period))
        now = time.perf_counter()
        if self.last_iter_at is not None:
            inst = 1.0 / max(now - self.last_iter_at, 1e-6)
            self._rate_hz = inst if self._rate_hz == 0 else 0.8 * self._rate_hz + 0.2 * inst
        self.last_iter_at = now
        r = result.report
        timings = {
            "sampling": r.sampling_ms,
            "rollout": r.rollout_ms,
            "cost": r.cost_ms,
            "update": r.update_ms,
            "step": r.total_ms,
            "iteration": (now - t0) * 1e3,
            "predicted_ahead": ahead * 1e3,
            **self.pool.timings_ms(),
        }
        assert capture.controls is not None and capture.costs is not None
        record = IterationRecord(
            self.scenario, state0, env, specs, capture.controls, capture.groups, capture.costs
        )
        with self._lock:
            self.iterations += 1
            self._snapshot = Snapshot(
                state.episode, sampled, r, timings, self._rate_hz, state.sim_time, record
            )
        if self.settings.pace == "realtime":  # the next noise while the next State comes
            self.controller.prepare(bound.alternatives)

    def _apply_config(self) -> None:
        """Make the accepted bundle the controller's (between iterations): a new M3P2I
        keeping the means and temperatures where the horizon and the controls allow, a
        new pool on the new rollout model, skills bound afresh, and the spec the workers
        rebuild from."""
        with self._config_lock:
            new, self._pending = self._pending, None
            if new is None:
                return
            version, changes = self._accepted, dict(self._changes)
        old = self.controller
        self.scenario = new
        self.ccfg = new.cfg.controller
        self.control_period = float(new.cfg.control_period)
        self.controller = M3P2I(self.ccfg, seed=self.settings.seed)
        if old.T == self.controller.T and old.nu == self.controller.nu:
            self.controller.warm_from(old)
        self.spec = scenario_spec(new)
        self.close()
        self._pool = self._new_pool(new)
        self._predict_model = self._predict_copy(new)
        self._bound, self._bound_keys, self._checked = None, (), None
        with self._config_lock:
            self._applied, self._applied_changes = version, changes
        self.log.info("config version %d applied", version)
