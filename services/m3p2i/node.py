"""The M3P2I controller service: State + Plan in, Command out.

Subscriptions: ``m3p2i/<robot>/state`` and ``m3p2i/<robot>/plan``, both handled on
the transport's thread (the handlers only keep the message and wake the control
thread; a newer State replaces one not yet taken, so only the latest is used).
The latest plan's alternatives ``PlanAlternative(action, params)`` become
``CostSpec(action, params)`` and, through ``scenario.sampled`` (the specs it
samples: pick-place adds a fine-noise copy to a plan of one) and
``scenario.skills``, the controller's alternatives and costs; the
``controller/state`` reply lists those sampled alternatives, one per weight
share. Every new State triggers one M3P2I
iteration on the controller's own thread (never on a bus thread), whose
command is published on ``m3p2i/<robot>/cmd`` as
``Command(ctrl, for_sim_time=state.sim_time, episode=state.episode)``.

Pacing (``pace``):
  * ``lockstep``: one iteration per State, as fast as they come (the sim
    bridge waits for the command before it steps);
    With ``plan_sync`` it first waits for the plan made from the State's own
    observation (the AIP then answers every observation), which makes a
    lock-step episode repeatable and its plan changes act at once;
  * ``realtime``: paced by state arrival, but at most one iteration per
    control period of wall time: a State arriving early waits for the period
    to end and the newest State at that moment is used.

Latency prediction (realtime, ``predict_latency``; the scenario's default:
on for pick-place, off for push-pull, where it made realtime runs slower): the world
does not wait for the command, which takes effect an iteration's time after
the State it answers (30 to 60 ms for pick-place on 2 cores, about a control
period). The node plans from the State predicted at that moment instead: the
rollout model steps the State ``L`` s ahead under the command the robot is
still executing (the last one sent), and the environment's moving points go
``L`` ahead too (``EnvState.ahead``). ``L`` is the median, over the last
``latency_window`` iterations, of the latency the bridge reports in the State
(``State.command_latency``: from the State a command answers to the tick that
applied it, so both network hops and the bridge's tick are in it, measured
on the robot's clock alone), or, from a bridge that does not report it, of
the node's own wall time from a State's arrival to its command; at most two
control periods, so that a single slow iteration does not throw the next
prediction off. In lock-step the latency
is zero (the world waits) and nothing is predicted.

Plans and episodes. The episode is the bridge's: a plan is kept only if it is
of the newest State's episode (or of the next one, until that episode's first
State comes); a plan of any other episode (a stale one, or a made-up 2**62) is
dropped and counted, so no plan can take the controller away from the robot's
episode. A plan is checked before it drives an iteration: its actions and
parameters must be ones the scenario can sample (``scenario.skills``), its
alternatives distinct, and all of them together at most ``max_plan_samples``
samples (default 4 x K), which bounds the work per iteration. A refused plan is
counted and logged once per cause, and the last good plan of the episode goes
on driving. An idle plan (``idle_success`` / ``idle_fail``: the planner has
nothing to do) is answered with the scenario's hold command, so that a
lock-step bridge goes on and the planner sees what happens next. Before any
plan of an episode the node sends no command by default (``idle_command="none"``;
the bridge holds the robot when commands go stale) and keeps that State: when
a plan of its episode arrives before a newer State, the State is answered at
once (a lock-step bridge waits for exactly that command). With
``idle_command="zero"`` it answers such a State with a zero command.

A State the node has answered already (same episode and sim time: a lock-step
bridge re-sends its State while it waits for the command) gets the same command
again, not a second iteration, so that a slow host does not change a lock-step
episode. A State whose ``episode`` differs from the previous one resets the
controller (means, temperatures, warm start). A command on the robot's key
that this node did not send is another controller's: counted and logged.
``controller/state`` reports the measured rate, which falls once iterations stop. A
State or a Plan older than the newest one of its episode (stale, replayed,
overtaken; ``runtime/order.py``) is dropped and counted.

Rollouts go through a :class:`~.pool.WorkerPool`: local threads plus, when
enabled, the remote workers of the pool. The queryable
``m3p2i/<robot>/controller/state`` answers ``InfoRequest`` with a
``ControllerState`` of the latest iteration (with ``detail``, also the best
sample of each alternative rolled out and its cost per term: :mod:`.inspect`).
``m3p2i/<robot>/controller/config`` reads or changes the scenario config at run
time (``ConfigRequest -> ConfigReply``: :mod:`.tuning`); an accepted change is
applied before the next iteration and reported in ``controller/state``.
"""

from __future__ import annotations

import copy
import os
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ...core.m3p2i.controller import M3P2I, IterationReport
from ...core.m3p2i.rollout import advance_state
from ...core.scenario import BoundSkills, FieldError, Scenario, state_problem
from ...core.types import Array, CostSpec
from ...schemas.messages import (
    Command,
    ConfigReply,
    ConfigRequest,
    ControllerState,
    InfoRequest,
    Name,
    Plan,
    PlanAlternative,
    State,
)
from ..runtime.bus import Bus, Publisher
from ..runtime.order import StreamOrder
from ..runtime.service import Service
from .inspect import BestTrajectories, Capture, IterationRecord
from .pool import WIRE_INF, PoolConfig, WorkerPool
from .tuning import HORIZON_FACTOR, Limits, check_change

__all__ = ["ControllerNode", "ControllerOptions", "scenario_spec"]


class ControllerOptions(BaseModel):
    """Options of the controller node.

    Attributes:
        threads: local rollout threads (default: all cores); 0 = remote only.
        pool: worker pool name.
        remote: use the pool's remote workers.
        deadline_s: per-iteration rollout deadline, s of wall time
            (default: 0.8 x the scenario's control period).
        pace: ``realtime`` or ``lockstep`` (see the module docstring).
        idle_command: ``none`` or ``zero``: what to send without a plan.
        seed: seed of the controller's sampler.
        predict_latency: realtime only: plan from the State predicted at the
            time the command takes effect (see the module docstring); ``None``:
            the scenario's default (its ``predict_latency``).
        latency_window: iterations whose median latency is the prediction's.
        plan_sync: lockstep only: before an iteration on the State of sim time
            ``t``, wait up to ``plan_sync_wait`` s of wall time for a plan of its
            episode made at ``t`` or later (with an AIP that answers every
            observation, ``AipConfig.every_observation``), so that a plan change
            drives the command of the very State it was observed in, as in-process.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    threads: int = Field(
        default_factory=lambda: os.cpu_count() or 1,
        ge=0,
        description="local rollout threads (default all cores, 0 = remote only)",
    )
    pool: Name = Field(default="default", description="rollout worker pool name")
    remote: bool = Field(default=True, description="use the pool's remote workers")
    deadline_s: float | None = Field(
        default=None,
        gt=0,
        lt=60,
        description="rollout deadline per iteration, s (default 0.8 x the control period)",
        json_schema_extra={"flags": ["--deadline"]},
    )
    pace: Literal["realtime", "lockstep"] = Field(
        default="realtime",
        description="realtime: paced by State arrival, at most one iteration per period; "
        "lockstep: one iteration per State (as the bridge's --clock)",
        json_schema_extra={"flags": ["--pace", "--clock"]},
    )
    idle_command: Literal["none", "zero"] = Field(
        default="none", description="command sent without a plan"
    )
    seed: int = Field(default=0, ge=0, description="sampler seed")
    predict_latency: bool | None = Field(
        default=None,
        description="realtime: plan from the State predicted at the time its command takes "
        "effect, the measured latency ahead (default: the scenario's)",
        json_schema_extra={"flags": ["--predict"]},
    )
    latency_window: int = Field(
        default=5, ge=1, le=100, description="iterations whose median latency is predicted"
    )
    plan_sync: bool = Field(
        default=False,
        description="lockstep: wait for the plan of each State's observation (needs an AIP "
        "with --every-observation)",
    )
    plan_sync_wait: float = Field(
        default=2.0, gt=0, le=60, description="lockstep: wall time to wait for that plan, s"
    )
    max_plan_samples: int | None = Field(
        default=None,
        ge=2,
        description="most samples of all a plan's alternatives together, per iteration "
        "(default 4 x the scenario's samples per alternative); a larger plan is refused",
    )

    @model_validator(mode="after")
    def _check_sync(self) -> ControllerOptions:
        if self.plan_sync and self.pace != "lockstep":
            raise ValueError(f"plan_sync: needs pace 'lockstep', got {self.pace!r}")
        if self.threads == 0 and not self.remote:
            raise ValueError("threads: 0 needs remote workers (no rollout capacity otherwise)")
        return self


#: Most ``controller/state`` queries per second answered (the rest: "busy").
INFO_RATE = 200.0


def scenario_spec(scenario: Scenario) -> dict[str, Any]:
    """``{"name", "config"}`` a worker rebuilds ``scenario`` from ({} = default config)."""
    cfg = scenario.cfg
    config = {} if cfg == type(cfg).model_validate({}) else cfg.model_dump(mode="json")
    return {"name": scenario.name, "config": config}


def _finite(x: Any) -> float:
    v = float(x)
    if np.isnan(v):
        return 0.0
    return float(np.clip(v, -WIRE_INF, WIRE_INF))


def _for(plan: Plan | None, state: State) -> bool:
    """Whether ``plan`` is of ``state``'s episode."""
    return plan is not None and plan.episode == state.episode


class PlanRefusedError(ValueError):
    """A plan the controller cannot carry out (the message says why)."""


@dataclass
class _Snapshot:
    episode: int
    alternatives: list[PlanAlternative]
    report: IterationReport | None
    timings: dict[str, float]
    rate_hz: float
    sim_time: float
    record: IterationRecord | None = None


class ControllerNode(Service):
    """The controller service of one robot (see the module docstring).

    Args:
        bus: the bus.
        robot, service_id: robot namespace and instance id.
        options: node options.
        scenario: the scenario bundle (from the registry, with any config overrides).
        health_period, owns_bus: see :class:`~m3p2i_aip.services.runtime.Service`.
    """

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        *,
        robot: str = "robot0",
        service_id: str = "0",
        options: ControllerOptions | None = None,
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        super().__init__(
            bus,
            "m3p2i",
            robot=robot,
            service_id=service_id,
            health_period=health_period,
            owns_bus=owns_bus,
        )
        self.options = options or ControllerOptions()
        self.scenario = scenario
        self.ccfg = self.scenario.cfg.controller
        self.control_period = float(self.scenario.cfg.control_period)
        deadline = self.options.deadline_s or 0.8 * self.control_period
        self.pool_config = PoolConfig(
            pool=self.options.pool,
            use_remote=self.options.remote,
            local_threads=self.options.threads,
            deadline_s=deadline,
        )
        self.controller = M3P2I(self.ccfg, seed=self.options.seed)
        self.spec = scenario_spec(self.scenario)
        self.pool: WorkerPool | None = None
        self._lock = threading.Lock()
        self._plan_came = threading.Condition(self._lock)
        self._wake = threading.Event()
        self._latest: State | None = None
        self._latest_at = 0.0  # monotonic s at which the latest State arrived
        self._taken_at = 0.0  # ... and the State of the running iteration
        self._latencies: deque[float] = deque(maxlen=self.options.latency_window)
        predict = self.options.predict_latency
        if predict is None:
            predict = self.scenario.predict_latency
        self.predict = predict and self.options.pace == "realtime"
        self._last_ctrl: Array | None = None
        # a private copy of the rollout model (the prediction changes its timestep),
        # made only for a node that predicts
        self._predict: tuple[mujoco.MjModel, mujoco.MjData] | None = None
        if self.predict:
            model = copy.deepcopy(self.scenario.rollout_model)
            self._predict = (model, mujoco.MjData(model))
        self._unanswered: State | None = None
        self._plan: Plan | None = None  # the newest plan of the States' episode
        self._next_plan: Plan | None = None  # a plan of the episode after it, if one came first
        self._good: Plan | None = None  # the newest plan checked and found usable
        self._checked: Plan | None = None  # the plan checked last (usable or not)
        self._state_episode: int | None = None  # the episode of the newest State
        self._states = StreamOrder()  # stale States are dropped
        self._plans = StreamOrder()  # and stale Plans of the episode
        self._episode: int | None = None  # the episode the controller's means are of
        self.max_plan_samples = self.options.max_plan_samples or (
            4 * self.ccfg.samples_per_alternative
        )
        self._bound_keys: tuple[str, ...] = ()
        self._bound: BoundSkills | None = None
        self._sampled: list[PlanAlternative] = []
        self._thread: threading.Thread | None = None
        self._cmd: Publisher[Command] | None = None
        self._next_due = 0.0
        self._last_iter_at: float | None = None
        self._rate_hz = 0.0
        self._snapshot = _Snapshot(0, [], None, {}, 0.0, 0.0)
        self.iterations = 0
        self.resets = 0
        self.skipped = 0
        self.sync_timeouts = 0
        self.duplicates = 0
        self.refused_plans = 0
        self.foreign_commands = 0
        self._answered: tuple[int, float, Array] | None = None
        self._sent: deque[tuple[int, float]] = deque(maxlen=64)  # (seq, wall_time) of ours
        # run-time config changes (controller/config, services/m3p2i/tuning.py): the
        # newest accepted bundle waits for the next iteration
        self._limits = Limits(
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
        self._best = BestTrajectories()

    # -- lifecycle ------------------------------------------------------------------
    def _new_pool(self) -> WorkerPool:
        return WorkerPool(
            self.bus if self.options.remote else None,
            self.scenario.rollout_model,
            self.scenario.layout,
            self.ccfg.horizon,
            self.ccfg.dt,
            self.pool_config,
        )

    def setup(self) -> None:
        """Pool, publisher, subscriptions, queryables and the control thread."""
        self.pool = self._new_pool()
        self._cmd = self.bus.publisher(self.keys.cmd, Command, control=True)
        # both handlers only store the message and wake the control thread: they run
        # on the transport's thread, saving a worker thread's wake-up per State
        self.bus.subscribe(self.keys.plan, Plan, self._on_plan, on_transport_thread=True)
        self.bus.subscribe(self.keys.state, State, self._on_state, on_transport_thread=True)
        # every command on this robot's key: one that is not ours is another controller's
        self.bus.subscribe(self.keys.cmd, Command, self._on_command, on_transport_thread=True)
        self.bus.queryable(
            self.keys.controller_state, InfoRequest, ControllerState, self._on_info,
            max_rate=INFO_RATE,
        )  # fmt: skip
        self.bus.queryable(
            self.keys.controller_config, ConfigRequest, ConfigReply, self._on_config,
            max_rate=INFO_RATE,
        )  # fmt: skip
        self._thread = threading.Thread(target=self._loop, name="m3p2i:control", daemon=True)
        self._thread.start()

    def teardown(self) -> None:
        """Stop the control thread and release the pool."""
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.pool is not None:
            self.pool.close()
        self._best.close()

    # -- inputs ---------------------------------------------------------------------
    def _on_plan(self, plan: Plan) -> None:
        """Keep a plan of the newest State's episode (or of the next, until its first State
        comes); one of any other episode is dropped and counted: the episode is the
        bridge's, so a plan of a stale or made-up episode cannot take the controller."""
        if plan.robot != self.keys.robot:
            self.reject(self.keys.plan, f"a plan of robot {plan.robot!r}")
            return
        with self._lock:
            episode = self._state_episode
            if episode is not None and plan.episode != episode:
                if plan.episode == episode + 1:
                    self._next_plan = plan
                else:
                    why = f"plan of episode {plan.episode}, the States are of episode {episode}"
                    self.reject(self.keys.plan, why, counter="dropped")
                return
            stale = self._plans.stale(plan.episode, plan.sim_time, plan.wall_time)
            if stale is not None:  # replayed, or overtaken by a newer plan
                self.reject(self.keys.plan, f"a plan of {stale}", counter="dropped")
                return
            self._plan = plan
            self._plan_came.notify_all()
            held = self._unanswered
            if held is None or self._latest is not None or not _for(plan, held):
                return
            self._unanswered = None
            self._latest = held
        self._wake.set()

    def _on_state(self, state: State) -> None:
        problem = state_problem(self.scenario, state)
        if state.robot != self.keys.robot:
            problem = f"a State of robot {state.robot!r}"
        if problem is not None:
            self.reject(self.keys.state, problem)
            return
        with self._lock:
            why = self._states.stale(state.episode, state.sim_time, state.wall_time)
            if why is not None:
                self.reject(self.keys.state, f"a State of {why}", counter="dropped")
                return
            if state.episode != self._state_episode:
                self._state_episode = state.episode
                if _for(self._next_plan, state):
                    self._plan, self._next_plan = self._next_plan, None
                    self._plan_came.notify_all()
            self._latest = state
            self._latest_at = time.monotonic()
            self._unanswered = None
        self._wake.set()

    def _on_command(self, cmd: Command) -> None:
        if cmd.robot == self.keys.robot and (cmd.seq, cmd.wall_time) in self._sent:
            return  # our own (a copy of ours for another robot is counted below)
        self.foreign_commands += 1
        self.reject(self.keys.cmd, f"another controller commands robot {cmd.robot!r} "
                    f"(episode {cmd.episode}, for t={cmd.for_sim_time:.3f} s)",
                    counter="dropped")  # fmt: skip

    def _take_state(self) -> State | None:
        with self._lock:
            state, self._latest = self._latest, None
            self._taken_at = self._latest_at
            return state

    def _loop(self) -> None:
        while not self.stop_event.is_set():
            if not self._wake.wait(0.2):
                continue
            self._wake.clear()
            if self.options.pace == "realtime":
                delay = self._next_due - time.monotonic()
                if delay > 0 and self.stop_event.wait(delay):
                    return
            state = self._take_state()
            if state is None or self.stop_event.is_set():
                continue
            self._next_due = time.monotonic() + self.control_period
            answered = self._answered
            if (
                answered is not None
                and answered[0] == state.episode
                and abs(answered[1] - state.sim_time) < 1e-9
            ):
                # the same State again (a lock-step bridge re-sends it while it waits):
                # the same command again, not a second iteration that would move the means
                self.duplicates += 1
                self._publish(state, answered[2])
                continue
            if self.options.plan_sync:
                self._await_plan(state)
            try:
                self.iterate(state)
            except Exception as exc:
                self.skipped += 1
                if self.skipped in (1, 10, 100) or self.skipped % 1000 == 0:
                    self.log.exception(
                        "iteration at sim time %.3f failed (%d so far): %s",
                        state.sim_time, self.skipped, exc,
                    )  # fmt: skip

    def _await_plan(self, state: State) -> None:
        """``plan_sync``: wait for a plan made at ``state``'s sim time (or a later episode)."""
        deadline = time.monotonic() + self.options.plan_sync_wait
        with self._plan_came:
            while not self.stop_event.is_set():
                p = self._plan
                if (
                    p is not None
                    and p.episode == state.episode
                    and (p.sim_time >= state.sim_time - 1e-6)
                ):
                    return
                if self._state_episode != state.episode:
                    return  # a newer episode's State came: this one is moot
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self.sync_timeouts += 1
                    if self.sync_timeouts in (1, 10, 100) or self.sync_timeouts % 1000 == 0:
                        self.log.warning(
                            "no plan for t=%.3f s within %.2f s: using the last (%d so far)",
                            state.sim_time, self.options.plan_sync_wait, self.sync_timeouts,
                        )  # fmt: skip
                    return
                self._plan_came.wait(min(remaining, 0.1))

    # -- one iteration ----------------------------------------------------------------
    def _ahead(self) -> float:
        """How far ahead (s) to predict the State: the median latency of the last
        iterations in realtime with ``predict_latency``, else 0."""
        if not self._latencies:
            return 0.0
        return float(statistics.median(self._latencies))

    def _skills(
        self, alternatives: list[PlanAlternative]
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
                self._skills(list(plan.alternatives))
            except PlanRefusedError as exc:
                self.refused_plans += 1
                self.reject(self.keys.plan, f"plan of t={plan.sim_time:.2f} s refused: {exc}")
                return good
        with self._lock:
            self._good = plan
        return plan

    def _publish(self, state: State, ctrl: Array) -> None:
        assert self._cmd is not None
        self._answered = (state.episode, state.sim_time, ctrl)
        cmd = Command(
            seq=self._cmd.next_seq(),
            sim_time=state.sim_time,
            robot=self.keys.robot,
            episode=state.episode,
            ctrl=ctrl,
            for_sim_time=state.sim_time,
        )
        self._sent.append((cmd.seq, cmd.wall_time))
        self._cmd.put(cmd)

    def iterate(self, state: State) -> Array | None:
        """Run one iteration on ``state`` and publish its command; returns it (nu,)."""
        if self._pending is not None:
            self._apply_config()
        assert self.pool is not None
        if self._episode != state.episode:
            if self._episode is not None:
                self.log.info("episode %d -> %d: controller reset", self._episode, state.episode)
                self.resets += 1
            self.controller.reset()
            self._last_ctrl = None
            self._episode = state.episode
        plan = self._plan_for(state)
        if plan is None:
            if self.options.idle_command == "none":
                with self._lock:
                    if self._latest is None:
                        self._unanswered = state  # answered when its plan arrives
                return None
            zero = np.zeros(self.ccfg.nu)
            self._publish(state, zero)
            self._last_ctrl = zero
            return zero
        if plan.status != "action":
            # the planner has nothing to do (idle_success, idle_fail): hold the robot, so
            # that a lock-step bridge goes on and the planner sees what happens next
            hold = self.scenario.hold_command(self._last_ctrl)
            self._publish(state, hold)
            self._last_ctrl = hold
            return hold
        alternatives = list(plan.alternatives)
        t0 = time.perf_counter()
        bound, specs, sampled = self._skills(alternatives)
        state0 = self.scenario.rollout_state(state.qpos, state.qvel, state.sim_time)
        env = self.scenario.env(state.extras, state.sim_time)
        ahead = 0.0
        if (
            self._predict is not None
            and self._last_ctrl is not None
            and (ahead := self._ahead()) > 0
        ):
            m, d = self._predict
            state0 = advance_state(m, d, state0, self._last_ctrl, ahead)
            env = env.ahead(ahead)
        self.pool.bind(state0, env, bound.costs, specs, self.spec)
        capture = Capture(self.pool)  # keeps the samples and costs (no copy) for detail queries
        result = self.controller.step(bound.alternatives, capture)
        command = result.command
        if not np.all(np.isfinite(command)):
            self.log.error("non-finite command %s replaced by zeros", command)
            command = np.zeros(self.ccfg.nu)
        self._publish(state, command)
        self._last_ctrl = command
        if self.predict:
            latency = state.command_latency
            if latency is None:  # the bridge does not report it: our own part of it
                latency = time.monotonic() - self._taken_at
            self._latencies.append(min(max(latency, 0.0), 2 * self.control_period))
        now = time.perf_counter()
        if self._last_iter_at is not None:
            inst = 1.0 / max(now - self._last_iter_at, 1e-6)
            self._rate_hz = inst if self._rate_hz == 0 else 0.8 * self._rate_hz + 0.2 * inst
        self._last_iter_at = now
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
            self._snapshot = _Snapshot(
                state.episode, sampled, r, timings, self._rate_hz, state.sim_time, record
            )
        if self.options.pace == "realtime":  # the next noise while the next State comes
            self.controller.prepare(bound.alternatives)
        return command

    # -- introspection ----------------------------------------------------------------
    def controller_state(self, detail: bool = False) -> ControllerState:
        """The latest iteration's figures as a ``ControllerState``; with ``detail`` also
        the best sample of each alternative, rolled out and scored per term."""
        with self._lock:
            snap = self._snapshot
        reps = snap.report.alternatives if snap.report is not None else []
        alts = snap.alternatives if reps else []
        best = []
        if detail and reps and snap.record is not None:
            best = self._best(snap.record)
        with self._config_lock:
            version, changes = self._applied, dict(self._applied_changes)
        return ControllerState(
            sim_time=snap.sim_time,
            robot=self.keys.robot,
            episode=snap.episode,
            alternatives=alts,
            weight_shares=np.array([_finite(a.weight_share) for a in reps]),
            best_costs=np.array([_finite(a.best_cost) for a in reps]),
            eta=np.array([_finite(a.eta) for a in reps]),
            beta=np.array([_finite(a.beta) for a in reps]),
            timings_ms={k: _finite(v) for k, v in snap.timings.items()},
            rate_hz=max(_finite(self._measured_rate(snap.rate_hz)), 0.0),
            config_version=version,
            config_changes=changes,
            best=best,
        )

    def _measured_rate(self, rate: float) -> float:
        """The smoothed rate, or less once the last iteration is older than its period:
        a controller that stopped iterating reports it (1 / the time since, 0 after 10 s)."""
        last = self._last_iter_at
        if last is None or rate <= 0:
            return 0.0
        age = time.perf_counter() - last
        if age > 10.0:
            return 0.0
        return min(rate, 1.0 / age) if age > 1.0 / rate else rate

    def _on_info(self, request: InfoRequest) -> ControllerState:
        return self.controller_state(detail=request.detail)

    # -- run-time config (controller/config) ------------------------------------------
    def _on_config(self, request: ConfigRequest) -> ConfigReply:
        """Read the config, or check a change (services/m3p2i/tuning.py) and keep it for
        the next iteration; a refused change leaves everything as it was."""
        with self._config_lock:
            base = self._pending or self.scenario
            version, changes = self._accepted, dict(self._changes)
        with self._lock:
            good = self._good
        plan = [CostSpec(a.action, dict(a.params)) for a in good.alternatives] if good else []
        reply = {"robot": self.keys.robot, "version": version, "changes": changes}
        try:
            new = check_change(base, request.values, plan, self._limits)
        except FieldError as exc:
            self.reject(self.keys.controller_config, str(exc))
            return ConfigReply(
                ok=False, error=str(exc), field=exc.field,
                config=base.cfg.model_dump(mode="json"), **reply,
            )  # fmt: skip
        if request.values:
            with self._config_lock:
                self._pending = new
                self._accepted += 1
                self._changes.update(request.values)
                reply.update(version=self._accepted, changes=dict(self._changes))
            self.log.info("config change %d accepted: %s", reply["version"], request.values)
        return ConfigReply(ok=True, config=new.cfg.model_dump(mode="json"), **reply)

    def _apply_config(self) -> None:
        """Make the accepted bundle the controller's (on the control thread, between
        iterations): a new M3P2I keeping the means and temperatures where the horizon and
        the controls allow, a new pool on the new rollout model, skills bound afresh, and
        the spec the workers rebuild from."""
        with self._config_lock:
            new, self._pending = self._pending, None
            if new is None:
                return
            version, changes = self._accepted, dict(self._changes)
        old = self.controller
        self.scenario = new
        self.ccfg = new.cfg.controller
        self.control_period = float(new.cfg.control_period)
        self.controller = M3P2I(self.ccfg, seed=self.options.seed)
        if old.T == self.controller.T and old.nu == self.controller.nu:
            self.controller.u = old.u.copy()
            self.controller.means = dict(old.means)
            self.controller.betas = dict(old.betas)
            self.controller.beta_blend = old.beta_blend
        self.spec = scenario_spec(new)
        if self.pool is not None:
            self.pool.close()
        self.pool = self._new_pool()
        if self._predict is not None:
            model = copy.deepcopy(new.rollout_model)
            self._predict = (model, mujoco.MjData(model))
        self._bound, self._bound_keys, self._checked = None, (), None
        with self._config_lock:
            self._applied, self._applied_changes = version, changes
        self.log.info("config version %d applied", version)
