"""The simulated robot of any scenario: :class:`SimBridge` steps the scenario's world.

Reset builds a new world from the request through the scenario
(``Scenario.new_world``: case, seed, pose overrides and options, validated;
errors name the request field), with the bridge's default episode options
(``serve bridge --stick``, ...) under the request's own. The State's layout
and extras are the scenario's (its world module has the table). Commands are
kept until the next one; ``hold`` asks the world for its holding command
(velocities zero, a tool keeps what it holds); disturbances go to the world.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np
from pydantic import JsonValue

from ...core.scenario import BrakingWorld, FieldError, Scenario, World
from ...schemas.messages import Disturbance, ResetRequest
from .base import Array, BridgeError, RobotBridge, RobotReading

__all__ = ["SimBridge"]

_log = logging.getLogger("m3p2i.bridge.sim")


class SimBridge(RobotBridge):
    """A scenario's world stepped on demand (a :class:`RobotBridge` that simulates).

    Args:
        scenario: the scenario bundle (its world, starts and disturbances).
        options: default episode options (the scenario's ``options_model``
            fields), under those of each reset request.
    """

    simulated = True

    def __init__(self, scenario: Scenario, options: Mapping[str, JsonValue] | None = None) -> None:
        super().__init__()
        self.bundle = scenario
        self.scenario = scenario.name
        self.nu = scenario.cfg.controller.nu
        self.state_size = scenario.state_size
        self.defaults: dict[str, JsonValue] = dict(options or {})
        self.world: World | None = None
        self._ctrl = np.zeros(self.nu)
        self._holding = False  # since hold(), until the next command or reset

    def _request(self, request: ResetRequest) -> ResetRequest:
        if not self.defaults:
            return request
        return request.model_copy(update={"options": {**self.defaults, **request.options}})

    def _world(self) -> World:
        if self.world is None:
            raise BridgeError("episode", "no episode yet: send a reset first")
        return self.world

    # -- RobotBridge ------------------------------------------------------------------
    def check_reset(self, request: ResetRequest) -> None:
        """Check the request as the scenario would build it (raises :class:`BridgeError`)."""
        try:
            self.bundle.check_request(self._request(request))
        except FieldError as exc:
            raise BridgeError(exc.field, exc.reason) from None

    def reset(self, request: ResetRequest) -> int:
        """Build the new episode's world; return the new episode id."""
        try:
            world = self.bundle.new_world(self._request(request))
        except FieldError as exc:
            raise BridgeError(exc.field, exc.reason) from None
        self.world = world
        self._ctrl = np.zeros(self.nu)  # a new episode starts still, tools idle
        self._holding = False
        self.episode += 1
        _log.info(
            "episode %d: %s case %s seed %d", self.episode, self.scenario, request.case,
            request.seed,
        )  # fmt: skip
        return self.episode

    def read_state(self) -> RobotReading:
        return self._world().read()

    def ctrl_limits(self) -> tuple[Array, Array]:
        """The scenario controller's bounds (``u_min``, ``u_max``)."""
        c = self.bundle.cfg.controller
        return np.asarray(c.u_min, np.float64), np.asarray(c.u_max, np.float64)

    def apply_command(self, ctrl: Array) -> None:
        """Keep ``ctrl`` (``nu`` values; MuJoCo clamps to the actuators' ranges)."""
        self._ctrl = self.check_ctrl(ctrl).copy()
        self._holding = False

    def hold(self) -> None:
        """The scenario's holding command after the current one (a tool keeps its grip);
        a world that brakes its robot (:class:`BrakingWorld`) does so until it stands."""
        self._ctrl = self.bundle.hold_command(self._ctrl)
        self._holding = True

    def advance(self, duration: float) -> None:
        """Step the world ``duration`` s of sim time with the command (braking while held)."""
        world = self._world()
        if self._holding and isinstance(world, BrakingWorld):
            world.brake(self._ctrl, duration)
        else:
            world.step(self._ctrl, duration)

    def apply_disturbance(self, disturbance: Disturbance) -> None:
        """The world applies it (:class:`BridgeError` names the field it refuses)."""
        try:
            self._world().apply_disturbance(disturbance)
        except FieldError as exc:
            raise BridgeError(exc.field, exc.reason) from None
