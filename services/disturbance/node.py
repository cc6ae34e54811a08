"""The disturbance node: scripted and on-demand disturbances for the bridge.

Keys (robot namespace ``m3p2i/<robot>/``):

- subscribes :class:`State` on ``state`` (latest only: sim time, robot and goal
  positions for the script) and :class:`Observation` on ``observation``;
- publishes :class:`Disturbance` on ``disturbance`` (each script entry once per
  episode, see :mod:`.script`);
- answers ``disturbance/inject`` (:class:`Disturbance` -> :class:`Ack`): the
  request is checked (robot, kind/target pair, finite pose) and forwarded on
  ``disturbance``; ``Ack.ok`` is False with the reason otherwise.
"""

from __future__ import annotations

import threading

from ...schemas.messages import Ack, Disturbance, Observation, State
from ..runtime.bus import Bus, Publisher
from ..runtime.service import Service
from .script import DisturbanceScheduler, DisturbanceScript, check_disturbance

__all__ = ["DisturbanceNode"]


class DisturbanceNode(Service):
    """Publishes a script's disturbances and forwards injected ones.

    Args:
        bus: the bus.
        script: the disturbance script (empty: injection only).
        robot: robot namespace.
        service_id: instance id.
        health_period: seconds between Health messages.
        owns_bus: close the bus on shutdown.

    Attributes:
        sent: disturbances published (scripted and injected).
    """

    def __init__(
        self,
        bus: Bus,
        script: DisturbanceScript | None = None,
        *,
        robot: str,
        service_id: str = "0",
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        super().__init__(
            bus, "disturbance", robot=robot, service_id=service_id,
            health_period=health_period, owns_bus=owns_bus,
        )  # fmt: skip
        self.scheduler = DisturbanceScheduler(script or DisturbanceScript(), self.keys.robot)
        self._lock = threading.Lock()
        self._pub: Publisher[Disturbance] | None = None
        self.sent = 0

    def setup(self) -> None:
        """Declare the Disturbance publisher, the subscriptions and the inject queryable."""
        self._pub = self.bus.publisher(self.keys.disturbance, Disturbance)
        self.bus.subscribe(self.keys.state, State, self._on_state, latest_only=True)
        self.bus.subscribe(self.keys.observation, Observation, self._on_observation)
        self.bus.queryable(self.keys.disturbance_inject, Disturbance, Ack, self._on_inject)

    def _send(self, disturbance: Disturbance, origin: str) -> None:
        assert self._pub is not None
        self._pub.put(disturbance.model_copy(update={"seq": self._pub.next_seq()}))
        self.sent += 1
        self.log.info(
            "%s disturbance at t=%.2f s: %s %s", origin, disturbance.sim_time,
            disturbance.kind, disturbance.target,
        )  # fmt: skip

    def _on_state(self, state: State) -> None:
        if state.robot != self.keys.robot:
            self.bus.stats.add(self.keys.state, "rejected")
            return
        with self._lock:
            due = self.scheduler.on_state(state)
        for disturbance in due:
            self._send(disturbance, "scripted")

    def _on_observation(self, obs: Observation) -> None:
        if obs.robot != self.keys.robot:
            self.bus.stats.add(self.keys.observation, "rejected")
            return
        with self._lock:
            due = self.scheduler.on_observation(obs)
        for disturbance in due:
            self._send(disturbance, "scripted")

    def _on_inject(self, disturbance: Disturbance) -> Ack:
        error = check_disturbance(disturbance, self.keys.robot)
        if error is not None:
            self.bus.stats.add(self.keys.disturbance_inject, "rejected")
            self.log.warning("refused injected disturbance: %s", error)
            return Ack(ok=False, error=error)
        self._send(disturbance, "injected")
        return Ack(ok=True)
