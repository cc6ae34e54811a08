"""The M3P2I controller service: State + Plan in, Command out.

Every new State runs one M3P2I iteration on the controller's own thread; what it
decides (pacing, latency prediction, which States and plans it takes) is
:class:`~.control.ControlLogic`'s, and this node turns the bus's callbacks into calls
on it. Keys, pacing, latency prediction, plans and episodes: docs/nodes.md.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ...core.scenario import FieldError, Scenario
from ...schemas.messages import (
    Command,
    ConfigReply,
    ConfigRequest,
    ControllerState,
    InfoRequest,
    Name,
    Plan,
    State,
)
from ..runtime.bus import Bus, Publisher
from ..runtime.service import Service
from .control import ControlLogic, ControlSettings, Refusal, Reply, scenario_spec
from .inspect import BestTrajectories
from .pool import WIRE_INF, PoolConfig, WorkerPool

__all__ = ["ControllerNode", "ControllerOptions", "scenario_spec"]


class ControllerOptions(BaseModel):
    """Options of the controller node.

    Attributes:
        threads: local rollout threads (default: all cores); 0 = remote only.
        pool: worker pool name.
        remote: use the pool's remote workers.
        deadline_s: per-iteration rollout deadline, s of wall time
            (default: 0.8 x the scenario's control period).
        pace: ``realtime`` or ``lockstep`` (docs/nodes.md, "Pacing").
        iterate: realtime only: ``period`` (at most one iteration per control period)
            or ``state`` (the next as soon as a State newer than the last came).
        idle_command: ``none`` or ``zero``: what to send without a plan.
        seed: seed of the controller's sampler.
        predict_latency: realtime only: plan from the State predicted at the
            time the command takes effect (docs/nodes.md); ``None``:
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
    iterate: Literal["period", "state"] = Field(
        default="period",
        description="realtime: at most one iteration per control period, or the next as soon "
        "as a newer State came",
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


def _finite(x: Any) -> float:
    v = float(x)
    if np.isnan(v):
        return 0.0
    return float(np.clip(v, -WIRE_INF, WIRE_INF))


class ControllerNode(Service):
    """The controller service of one robot (docs/nodes.md, "The controller").

    Args:
        bus: the bus.
        robot, service_id: robot namespace and instance id.
        options: node options.
        scenario: the scenario bundle (from the registry, with any config overrides).
        health_period, owns_bus: see :class:`~m3p2i_aip.services.runtime.Service`.

    ``logic`` holds the controller, its scenario and its counters.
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
        self.options = o = options or ControllerOptions()
        deadline = o.deadline_s or 0.8 * float(scenario.cfg.control_period)
        self.pool_config = PoolConfig(
            pool=o.pool, use_remote=o.remote, local_threads=o.threads, deadline_s=deadline
        )
        settings = ControlSettings(
            robot=self.keys.robot, pace=o.pace, iterate=o.iterate, idle_command=o.idle_command,
            seed=o.seed,
            predict_latency=o.predict_latency, latency_window=o.latency_window,
            plan_sync=o.plan_sync, plan_sync_wait=o.plan_sync_wait,
            max_plan_samples=o.max_plan_samples,
        )  # fmt: skip
        self.logic = ControlLogic(
            scenario, settings, self._new_pool, self._publish, self._refused, log=self.log
        )
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._cmd: Publisher[Command] | None = None
        self.foreign_commands = 0
        self._sent: deque[tuple[int, float]] = deque(maxlen=64)  # (seq, wall_time) of ours
        self._best = BestTrajectories()

    # -- lifecycle ------------------------------------------------------------------
    def _new_pool(self, scenario: Scenario) -> WorkerPool:
        c = scenario.cfg.controller
        return WorkerPool(
            self.bus if self.options.remote else None, scenario.rollout_model,
            scenario.layout, c.horizon, c.dt, self.pool_config,
        )  # fmt: skip

    def setup(self) -> None:
        """Pool, publisher, subscriptions, queryables and the control thread."""
        self.logic.open()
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
        self.logic.close()
        self._best.close()

    # -- inputs ---------------------------------------------------------------------
    def _refused(self, refusal: Refusal) -> None:
        key = {"state": self.keys.state, "plan": self.keys.plan,
               "config": self.keys.controller_config}[refusal.stream]  # fmt: skip
        self.reject(key, refusal.reason, counter=refusal.counter)

    def _on_plan(self, plan: Plan) -> None:
        refusal, wake = self.logic.offer_plan(plan)
        if refusal is not None:
            self._refused(refusal)
        if wake:
            self._wake.set()

    def _on_state(self, state: State) -> None:
        refusal = self.logic.offer_state(state)
        if refusal is not None:
            self._refused(refusal)
            return
        self._wake.set()

    def _on_command(self, cmd: Command) -> None:
        if cmd.robot == self.keys.robot and (cmd.seq, cmd.wall_time) in self._sent:
            return  # our own (a copy of ours for another robot is counted below)
        self.foreign_commands += 1
        self.reject(self.keys.cmd, f"another controller commands robot {cmd.robot!r} "
                    f"(episode {cmd.episode}, for t={cmd.for_sim_time:.3f} s)",
                    counter="dropped")  # fmt: skip

    def _loop(self) -> None:
        logic = self.logic
        while not self.stop_event.is_set():
            if not self._wake.wait(0.2):
                continue
            self._wake.clear()
            if self.options.pace == "realtime":
                delay = logic.next_due - time.monotonic()
                if delay > 0 and self.stop_event.wait(delay):
                    return
            state = logic.take()
            if state is None or self.stop_event.is_set():
                continue
            logic.answer(state, self.stop_event)

    def _publish(self, state: State, reply: Reply) -> None:
        assert self._cmd is not None
        cmd = Command(
            seq=self._cmd.next_seq(),
            sim_time=state.sim_time,
            robot=self.keys.robot,
            episode=state.episode,
            ctrl=reply.ctrl,
            for_sim_time=state.sim_time,
            plan=reply.plan,
            plan_start=reply.plan_start,
            plan_step=reply.plan_step,
        )
        self._sent.append((cmd.seq, cmd.wall_time))
        self._cmd.put(cmd)

    # -- introspection ----------------------------------------------------------------
    def controller_state(self, detail: bool = False) -> ControllerState:
        """The latest iteration's figures as a ``ControllerState``; with ``detail`` also
        the best sample of each alternative, rolled out and scored per term."""
        snap = self.logic.snapshot()
        reps = snap.report.alternatives if snap.report is not None else []
        alts = snap.alternatives if reps else []
        best = []
        if detail and reps and snap.record is not None:
            best = self._best(snap.record)
        version, changes = self.logic.applied_config()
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
        last = self.logic.last_iter_at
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
        try:
            new, version, changes = self.logic.offer_config(dict(request.values))
        except FieldError as exc:
            self._refused(Refusal("config", str(exc)))
            version, changes = self.logic.accepted_config()
            return ConfigReply(
                ok=False, error=str(exc), field=exc.field, robot=self.keys.robot,
                version=version, changes=changes,
                config=self.logic.config_base().cfg.model_dump(mode="json"),
            )  # fmt: skip
        if request.values:
            self.log.info("config change %d accepted: %s", version, request.values)
        return ConfigReply(
            ok=True, config=new.cfg.model_dump(mode="json"), robot=self.keys.robot,
            version=version, changes=changes,
        )  # fmt: skip
