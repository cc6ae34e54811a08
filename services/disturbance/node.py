"""The disturbance node: scripted and on-demand disturbances for the bridge.

Keys (robot namespace ``m3p2i/<robot>/``):

- subscribes :class:`State` on ``state/paced`` (the bridge's States at the control
  period, which the observer observes too) and :class:`Observation` on
  ``observation``, only what its schedules read: a script only what its
  entries need (an empty one, for injection only, neither; latest States
  only), the scenario's own schedule (pick-place's reactive hand) every State
  and Observation, which it pairs;
- asks the bridge to apply each disturbance (the ``bridge/disturbance`` query;
  the bridge publishes what it applied on ``disturbance``): each script entry
  once per episode (see :mod:`.script`) and what the scenario's own schedule
  decides (``Scenario.disturbance_schedule``);
- answers ``disturbance/inject`` (:class:`Disturbance` -> :class:`Ack`): the
  request is checked (robot, kind and target of the scenario, finite pose),
  sent to the bridge, and the reply is the bridge's verdict (``Ack.ok`` False
  with the reason: the node's check's or the bridge's).

A State or Observation a schedule cannot read is counted as rejected on its
key and skipped.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TypeVar

from ...core.scenario import DisturbanceSchedule, Scenario, state_problem
from ...schemas.messages import Ack, Disturbance, Observation, State
from ..runtime.bus import Bus, NoReplyError
from ..runtime.service import Service
from .script import DisturbanceScheduler, DisturbanceScript, check_disturbance, check_script

M = TypeVar("M", State, Observation)

__all__ = ["DisturbanceNode"]


class DisturbanceNode(Service):
    """Publishes a script's disturbances and forwards injected ones.

    Args:
        bus: the bus.
        scenario: the scenario bundle (kinds, targets, free places, its own schedule).
        script: the disturbance script (empty: the scenario's own schedule and
            injection only); ValueError if its entries do not fit the scenario.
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
        scenario: Scenario,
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
        script = script or DisturbanceScript()
        check_script(script, scenario)
        self.scenario = scenario
        self.script = DisturbanceScheduler(script, self.keys.robot, scenario)
        self.own: DisturbanceSchedule | None = scenario.disturbance_schedule(self.keys.robot)
        self.schedules: list[DisturbanceSchedule] = [self.script]
        if self.own is not None:
            self.schedules.append(self.own)
        self._lock = threading.Lock()
        self.sent = 0
        self.refused = 0
        self._seq = 0

    def setup(self) -> None:
        """Declare the subscriptions and the inject queryable."""
        # the scenario's own schedule pairs every Observation with its State: keep them all;
        # a script reads only what its entries need (every State received costs about
        # 0.35 ms of CPU, on the cores the controller needs; an empty script reads neither)
        paired = self.own is not None
        if paired or self.script.needs_state:
            self.bus.subscribe(
                self.keys.state_paced, State, self._on_state, latest_only=not paired, queue_size=64
            )
        if paired or self.script.needs_observation:
            self.bus.subscribe(self.keys.observation, Observation, self._on_observation)
        self.bus.queryable(self.keys.disturbance_inject, Disturbance, Ack, self._on_inject)

    def _send(self, disturbance: Disturbance, origin: str) -> Ack:
        """Ask the bridge to apply ``disturbance``; its Ack (applied, or why not)."""
        self._seq += 1
        request = disturbance.model_copy(update={"seq": self._seq})
        try:
            ack = self.bus.get_one(self.keys.bridge_disturbance, request, Ack, timeout=2.0)
        except NoReplyError as exc:
            ack = Ack(ok=False, error=f"bridge: no reply ({exc})")
        if ack.ok:
            self.sent += 1
            self.log.info(
                "%s disturbance at t=%.2f s: %s %s", origin, disturbance.sim_time,
                disturbance.kind, disturbance.target,
            )  # fmt: skip
        else:
            self.refused += 1
            self.log.warning("%s disturbance refused: %s", origin, ack.error)
        return ack

    def _on_state(self, state: State) -> None:
        self._schedule(self.keys.state_paced, state, [s.on_state for s in self.schedules])

    def _on_observation(self, obs: Observation) -> None:
        self._schedule(self.keys.observation, obs, [s.on_observation for s in self.schedules])

    def _schedule(self, key: str, msg: M, handlers: list[Callable[[M], list[Disturbance]]]) -> None:
        """Feed ``msg`` (a State or Observation on ``key``) to the schedules and send
        what falls due; a message of another robot or one a schedule cannot read is
        rejected and counted."""
        if msg.robot != self.keys.robot:
            self.reject(key, f"a message of robot {msg.robot!r}")
            return
        if isinstance(msg, State) and (problem := state_problem(self.scenario, msg)):
            self.reject(key, problem)
            return
        due: list[Disturbance] = []
        for handler in handlers:
            try:
                with self._lock:
                    due += handler(msg)
            except (ValueError, RuntimeError) as exc:  # unreadable input, no free place
                self.reject(key, str(exc))
        for disturbance in due:
            self._send(disturbance, "scripted")

    def _on_inject(self, disturbance: Disturbance) -> Ack:
        error = check_disturbance(disturbance, self.keys.robot, self.scenario)
        if error is not None:
            self.reject(self.keys.disturbance_inject, f"injected disturbance: {error}")
            return Ack(ok=False, error=error)
        return self._send(disturbance, "injected")
