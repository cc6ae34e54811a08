"""A simulated robot stepped on demand: the command, hold and stepping every sim bridge shares.

:class:`SteppedWorldBridge` keeps the latest command and steps a world that
has ``step(ctrl, duration)``; subclasses build the world on reset and read
the state from it.
"""

from __future__ import annotations

from typing import Generic, Protocol, TypeVar

import numpy as np

from .base import Array, BridgeError, RobotBridge

__all__ = ["SteppableWorld", "SteppedWorldBridge"]


class SteppableWorld(Protocol):
    """A world that advances ``duration`` s of sim time under a constant command."""

    def step(self, ctrl: Array, duration: float) -> None: ...


W = TypeVar("W", bound=SteppableWorld)


class SteppedWorldBridge(RobotBridge, Generic[W]):
    """A :class:`RobotBridge` over a simulated world of type ``W`` (None until a reset).

    ``apply_command`` keeps the checked command (``nu`` values), ``hold`` zeroes it,
    ``advance`` steps the world with it.
    """

    nu: int

    def __init__(self) -> None:
        super().__init__()
        self.world: W | None = None
        self._ctrl = np.zeros(self.nu)

    def apply_command(self, ctrl: Array) -> None:
        """Keep ``ctrl`` (``nu`` values; MuJoCo clamps to the actuators' ranges)."""
        self._ctrl = self.check_ctrl(ctrl).copy()

    def hold(self) -> None:
        """A zero command: velocity actuators stop the robot where it is."""
        self._ctrl = np.zeros(self.nu)

    def advance(self, duration: float) -> None:
        """Step the world ``duration`` s of sim time (rounded to its timestep) with the command."""
        self._require_world().step(self._ctrl, duration)

    def _require_world(self) -> W:
        if self.world is None:
            raise BridgeError("episode", "no episode yet: send a reset first")
        return self.world
