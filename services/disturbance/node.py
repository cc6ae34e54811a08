"""The disturbance node: scripted and on-demand disturbances for the bridge.

Keys (robot namespace ``m3p2i/<robot>/``):

- subscribes :class:`State` on ``state`` (push-pull: latest only, sim time,
  robot and goal positions for the script; pick-place: every State, paired
  with its Observation) and :class:`Observation` on ``observation``; a
  push-pull script subscribes only what its entries read (an empty one, for
  injection only, neither);
- publishes :class:`Disturbance` on ``disturbance``: push-pull, each script
  entry once per episode (see :mod:`.script`); pick-place, the reactive
  case's three cube moves (see :mod:`.pick_place`);
- answers ``disturbance/inject`` (:class:`Disturbance` -> :class:`Ack`): the
  request is checked (robot, kind/target pair of the scenario, finite pose)
  and forwarded on ``disturbance``; ``Ack.ok`` is False with the reason otherwise.

A State or Observation the scenario's scheduler cannot read is counted as
rejected on its key and skipped.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Protocol, TypeVar

from ...schemas.messages import Ack, Disturbance, Observation, State
from ..runtime.bus import Bus, Publisher
from ..runtime.service import Service
from .pick_place import CubeHandScheduler, HandInputError
from .script import DisturbanceScheduler, DisturbanceScript, check_disturbance

M = TypeVar("M", State, Observation)

__all__ = ["SCHEDULERS", "DisturbanceNode", "Scheduler"]


class Scheduler(Protocol):
    """Decides the disturbances due on each State and Observation."""

    def on_state(self, state: State) -> list[Disturbance]: ...

    def on_observation(self, obs: Observation) -> list[Disturbance]: ...


def _pick_place(script: DisturbanceScript, robot: str) -> Scheduler:
    if script.disturbances:
        raise ValueError(
            "disturbance scripts are push-pull's; pick-place runs the reactive case's hand"
        )
    return CubeHandScheduler(robot)


#: Scenario name -> ``(script, robot) -> scheduler``.
SCHEDULERS: dict[str, Callable[[DisturbanceScript, str], Scheduler]] = {
    "push-pull": DisturbanceScheduler,
    "pick-place": _pick_place,
}


class DisturbanceNode(Service):
    """Publishes a script's disturbances and forwards injected ones.

    Args:
        bus: the bus.
        script: the disturbance script (empty: injection only; push-pull).
        scenario: a key of :data:`SCHEDULERS`.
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
        scenario: str = "push-pull",
        robot: str,
        service_id: str = "0",
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        super().__init__(
            bus, "disturbance", robot=robot, service_id=service_id,
            health_period=health_period, owns_bus=owns_bus,
        )  # fmt: skip
        try:
            make = SCHEDULERS[scenario]
        except KeyError:
            known = ", ".join(sorted(SCHEDULERS))
            raise ValueError(f"no disturbances for scenario {scenario!r}; known: {known}") from None
        self.scenario = scenario
        self.scheduler: Scheduler = make(script or DisturbanceScript(), self.keys.robot)
        self._lock = threading.Lock()
        self._pub: Publisher[Disturbance] | None = None
        self.sent = 0

    def setup(self) -> None:
        """Declare the Disturbance publisher, the subscriptions and the inject queryable."""
        self._pub = self.bus.publisher(self.keys.disturbance, Disturbance)
        # the pick-place hand pairs every Observation with its State: keep them all
        paired = isinstance(self.scheduler, CubeHandScheduler)
        # only what the scheduler reads: every State received costs about 0.35 ms of
        # CPU, on the cores the controller needs (an empty script reads neither)
        if getattr(self.scheduler, "needs_state", True):
            self.bus.subscribe(
                self.keys.state, State, self._on_state, latest_only=not paired, queue_size=64
            )
        if getattr(self.scheduler, "needs_observation", True):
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

    def _reject(self, key: str, reason: str) -> None:
        n = self.bus.stats.add(key, "rejected")
        if n in (1, 10, 100) or n % 1000 == 0:
            self.log.warning("rejected a message on %s (%d so far): %s", key, n, reason)

    def _on_state(self, state: State) -> None:
        self._schedule(self.keys.state, state, self.scheduler.on_state)

    def _on_observation(self, obs: Observation) -> None:
        self._schedule(self.keys.observation, obs, self.scheduler.on_observation)

    def _schedule(self, key: str, msg: M, on_message: Callable[[M], list[Disturbance]]) -> None:
        """Feed ``msg`` (a State or Observation on ``key``) to the scheduler and send
        what falls due; a message of another robot or one the hand cannot read is
        rejected and counted."""
        if msg.robot != self.keys.robot:
            self.bus.stats.add(key, "rejected")
            return
        try:
            with self._lock:
                due = on_message(msg)
        except HandInputError as exc:
            self._reject(key, str(exc))
            return
        for disturbance in due:
            self._send(disturbance, "scripted")

    def _on_inject(self, disturbance: Disturbance) -> Ack:
        error = check_disturbance(disturbance, self.keys.robot, self.scenario)
        if error is not None:
            self.bus.stats.add(self.keys.disturbance_inject, "rejected")
            self.log.warning("refused injected disturbance: %s", error)
            return Ack(ok=False, error=error)
        self._send(disturbance, "injected")
        return Ack(ok=True)
