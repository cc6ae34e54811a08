"""The AIP node: Observation -> Plan with the Active Inference planner core.

Subscribes ``observation``, publishes ``plan`` (1 Hz of sim time and at once on a
changed observation) and answers ``planner/state``; the task and the plan interface
are the scenario's. What it accepts and when it plans: docs/nodes.md.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ...core.aip import AipAgent, ObservationError, Planner, PlannerClock, validate_observation
from ...core.aip.selection import Plan as CorePlan
from ...core.scenario import Scenario
from ...core.types import Array, CostSpec
from ...schemas.messages import (
    InfoRequest,
    Observation,
    Plan,
    PlanAlternative,
    PlannerState,
    PlanStatus,
)
from ...schemas.messages import ParamValue as WireParam
from ..runtime.bus import Bus, Publisher
from ..runtime.order import StreamOrder
from ..runtime.service import Service

__all__ = ["AipConfig", "AipNode", "plan_alternative"]


class AipConfig(BaseModel):
    """Options of the AIP node.

    Attributes:
        planner_period: planner period in sim time, s (the paper: 1 Hz).
        every_observation: also answer an observation on which the planner did
            not run, with the current plan at the observation's sim time (a
            lock-step controller with ``plan_sync`` waits for it).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    planner_period: float = Field(
        default=1.0, gt=0.0, le=3600.0, description="planner period in sim time, s"
    )
    every_observation: bool = Field(
        default=False,
        description="answer every observation with the current plan (for m3p2i --plan-sync)",
    )


def plan_alternative(spec: CostSpec) -> PlanAlternative:
    """A CostSpec as a Plan's alternative (numbers in lists as floats)."""
    params: dict[str, WireParam] = {}
    for key, value in spec.params.items():
        params[key] = [float(v) for v in value] if isinstance(value, list | tuple) else value
    return PlanAlternative(action=spec.action, params=params, cost=spec.action)


def _same(a: Mapping[str, Array], b: Mapping[str, Array]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


class AipNode(Service):
    """Runs the planner on Observations and publishes Plans.

    Args:
        bus: the bus.
        scenario: the scenario bundle (task, plan interface, plan extras).
        config: planner period and repeats.
        robot: robot namespace.
        service_id: instance id.
        health_period: seconds between Health messages.
        owns_bus: close the bus on shutdown.

    Attributes:
        planned: planner runs (= Plans published, besides the repeats).
        repeated: ``every_observation`` repeats of the current plan.
        last_plan: the latest Plan published (or None).
    """

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        config: AipConfig | None = None,
        *,
        robot: str,
        service_id: str = "0",
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        super().__init__(
            bus, "aip", robot=robot, service_id=service_id, health_period=health_period,
            owns_bus=owns_bus,
        )  # fmt: skip
        self.config = config or AipConfig()
        self.scenario = scenario
        self._lock = threading.RLock()
        self._extras: Mapping[str, Array] = {}
        self.planner = Planner(
            AipAgent(scenario.task()),
            PlannerClock(self.config.planner_period),
            scenario.plan_interface(lambda: self._extras),
        )
        self._episode: int | None = None
        self._pub: Publisher[Plan] | None = None
        self._alternatives: list[PlanAlternative] = []
        self._status: PlanStatus = "idle_fail"
        self._step_ms = 0.0
        self._plan_sim_time = 0.0
        self.planned = 0
        self.repeated = 0
        self.last_plan: Plan | None = None
        self._order = StreamOrder()  # an Observation older than the newest is dropped

    def setup(self) -> None:
        """Declare the Plan publisher, the subscriptions and the planner/state queryable."""
        self._pub = self.bus.publisher(self.keys.plan, Plan)
        self.bus.subscribe(self.keys.observation, Observation, self._on_observation)
        self.bus.queryable(
            self.keys.planner_state, InfoRequest, PlannerState, self._on_info, max_rate=200.0
        )

    # -- planning -------------------------------------------------------------------
    def _on_observation(self, obs: Observation) -> None:
        if obs.robot != self.keys.robot:
            self.reject(self.keys.observation, f"observation of robot {obs.robot!r}")
            return
        try:
            validate_observation(self.planner.agent.spec, obs.values)
        except ObservationError as exc:
            self.reject(self.keys.observation, str(exc))
            return
        extras: dict[str, Array] = {}
        for name, shape in self.scenario.plan_extras.items():
            value = obs.extras.get(name)
            if value is None or value.shape != shape:
                got = None if value is None else value.shape
                self.reject(
                    self.keys.observation,
                    f"observation without a {shape} extras[{name!r}] (got {got})",
                )
                return
            extras[name] = value
        with self._lock:
            why = self._order.stale(obs.episode, obs.sim_time, obs.wall_time)
            if why is not None:  # replayed or overtaken: planning on it would go back
                self.reject(self.keys.observation, f"an observation of {why}", counter="dropped")
                return
            self._plan(obs, extras)

    def _plan(self, obs: Observation, extras: Mapping[str, Array]) -> None:
        """Run the planner on ``obs`` (``extras``: its plan extras) if due; publish the Plan.

        Called with the lock held.
        """
        if obs.episode != self._episode:
            if self._episode is not None:
                self.log.info("episode %d: beliefs reset", obs.episode)
            self._episode = obs.episode
            self.planner.agent.reset()
            self.planner.clock.reset()
        elif self._extras and not _same(extras, self._extras):
            self.log.info("plan extras changed in episode %d: replanning", obs.episode)
            self.planner.clock.reset()
        self._extras = extras
        t0 = time.perf_counter()
        plan = self.planner.step(obs.sim_time, obs.values)
        if plan is None:
            last = self.last_plan
            if self.config.every_observation and last is not None and last.episode == obs.episode:
                assert self._pub is not None
                self._pub.put(
                    last.model_copy(
                        update={
                            "seq": self._pub.next_seq(),
                            "sim_time": obs.sim_time,
                            "wall_time": time.time(),
                        }
                    )
                )
                self.repeated += 1
            return
        alternatives = [plan_alternative(spec) for spec in self.planner.costs(plan)]
        self._step_ms = (time.perf_counter() - t0) * 1e3
        assert self._pub is not None
        msg = Plan(
            seq=self._pub.next_seq(),
            sim_time=obs.sim_time,
            robot=self.keys.robot,
            episode=obs.episode,
            status=plan.status,
            alternatives=alternatives,
        )
        self._pub.put(msg)
        self.planned += 1
        if self.last_plan is None or (
            self.last_plan.status,
            [a.action for a in self.last_plan.alternatives],
        ) != (msg.status, [a.action for a in alternatives]):
            self.log.info(
                "episode %d t=%.2f s: %s %s",
                msg.episode,
                msg.sim_time,
                msg.status,
                [a.action for a in alternatives],
            )
        self.last_plan = msg
        self._alternatives = alternatives
        self._status = plan.status
        self._plan_sim_time = obs.sim_time

    # -- inspection -----------------------------------------------------------------
    @staticmethod
    def free_energies(plan: CorePlan | None) -> dict[str, float]:
        """``{"<factor>=<goal value>/<policy>": F + G}`` (nats) of the first selection of ``plan``.

        These are the free energies the policy posterior ``softmax(E - F - G)``
        of each backchaining step was computed from (first occurrence wins).
        """
        out: dict[str, float] = {}
        if plan is None or not plan.selections:
            return out
        for step in plan.selections[0].steps:
            ev = step.evaluation
            for i, policy in enumerate(ev.policies):
                key = f"{step.goal.factor}={step.goal.value}/{policy}"
                out.setdefault(key, float(ev.F[i] + ev.G[i]))
        return out

    def _on_info(self, request: InfoRequest) -> PlannerState:
        with self._lock:
            agent = self.planner.agent
            return PlannerState(
                sim_time=self._plan_sim_time,
                robot=self.keys.robot,
                episode=self._episode or 0,
                beliefs={name: agent.belief(name) for name in agent.models},
                free_energies=self.free_energies(self.planner.last_plan),
                status=self._status,
                alternatives=list(self._alternatives),
                step_ms=self._step_ms,
            )
