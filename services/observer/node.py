"""The observer node: State -> Observation on every state received.

Subscribes :class:`State` on ``m3p2i/<robot>/state/paced``, the bridge's States at
the control period (latest only: a slow observer skips states rather than lagging),
and publishes :class:`Observation` on ``m3p2i/<robot>/observation`` with the state's
``sim_time`` and
``episode`` and, in ``extras``, what the planner's actions take from the
state (push-pull: ``goal`` (2,) m; the scenario observer's ``planner_extras``).
The observation and its thresholds are the scenario's (``Scenario.observer``).
A state it cannot interpret (another robot or scenario, wrong shapes, no goal)
is counted as rejected on the state key and skipped; a State older than the
newest one of its episode (replayed, overtaken) is counted as dropped and skipped.
"""

from __future__ import annotations

from ...core.scenario import Scenario, StateObservationError, StateObserver, state_problem
from ...schemas.messages import Observation, State
from ..runtime.bus import Bus, Publisher
from ..runtime.order import StreamOrder
from ..runtime.service import Service

__all__ = ["ObserverNode"]


class ObserverNode(Service):
    """Publishes the scenario's symbolic observation of each State.

    Args:
        bus: the bus.
        scenario: the scenario bundle (its observer, with its config's thresholds).
        robot: robot namespace.
        service_id: instance id.
        health_period: seconds between Health messages.
        owns_bus: close the bus on shutdown.

    Attributes:
        published: Observations published.
        last: the latest Observation published (or None).
    """

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        *,
        robot: str,
        service_id: str = "0",
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        super().__init__(
            bus,
            "observer",
            robot=robot,
            service_id=service_id,
            health_period=health_period,
            owns_bus=owns_bus,
        )
        self.scenario = scenario
        self.observer: StateObserver = scenario.observer()
        self._pub: Publisher[Observation] | None = None
        self.published = 0
        self.last: Observation | None = None
        self._order = StreamOrder()  # a State older than the newest is dropped

    def setup(self) -> None:
        """Declare the Observation publisher and the State subscription."""
        self._pub = self.bus.publisher(self.keys.observation, Observation)
        self.bus.subscribe(self.keys.state_paced, State, self._on_state, latest_only=True)

    def _on_state(self, state: State) -> None:
        if state.robot != self.keys.robot:
            self.reject(self.keys.state_paced, f"state of robot {state.robot!r}")
            return
        problem = state_problem(self.scenario, state)
        if problem is not None:
            self.reject(self.keys.state_paced, problem)
            return
        why = self._order.stale(state.episode, state.sim_time, state.wall_time)
        if why is not None:  # replayed or overtaken: its Observation would be out of date
            self.reject(self.keys.state_paced, f"a State of {why}", counter="dropped")
            return
        try:
            values = self.observer(state)
        except StateObservationError as exc:
            self.reject(self.keys.state_paced, str(exc))
            return
        assert self._pub is not None
        obs = Observation(
            seq=self._pub.next_seq(),
            sim_time=state.sim_time,
            robot=self.keys.robot,
            episode=state.episode,
            values=values,
            extras=self.observer.planner_extras(state),
        )
        self._pub.put(obs)
        self.published += 1
        if self.last is None or self.last.values != values or self.last.episode != obs.episode:
            self.log.info("episode %d t=%.2f s: %s", obs.episode, obs.sim_time, values)
        self.last = obs
