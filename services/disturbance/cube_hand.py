"""The pick-place reactive case's scripted hand (pure: no bus, no simulator).

Three cube moves, their places drawn from the episode seed, each triggered by
the state of the task (``DisturbanceConfig`` holds the thresholds):

1. ``move_a_reaching``: while the gripper reaches for cube A (grasp point
   closer than ``reach_trigger`` m, not yet holding), cube A is put at a
   random place on the table;
2. ``steal_a``: once cube A has been carried ``lift_trigger`` m above where it
   rested, it is taken out of the gripper and put at another random place;
3. ``move_b_carrying``: after the re-grasp, once cube A is lifted again,
   cube B is moved to a random place.

A disturbance is *recovered* when the task gets back past the stage it
undid: reach (1), hold (2), preplace or placed (3).

:class:`CubeHand` decides; whoever owns the world applies the move: the
in-process loop (``services.loop_pick_place.Disturber``) puts the cube there
itself, the disturbance node sends it to the bridge as a
:class:`~m3p2i_aip.schemas.messages.Disturbance` (``DISTURBANCE_KINDS``).
Units: metres, radians.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from ...scenarios.pick_place.scene import CUBE_A, CUBE_B, SceneConfig
from ...scenarios.rotations import yaw_quat
from ...schemas.messages import DisturbanceKind

__all__ = [
    "DISTURBANCES",
    "DISTURBANCE_KINDS",
    "CubeHand",
    "CubeMove",
    "DisturbanceConfig",
    "is_recovered",
]

Array = npt.NDArray[np.float64]

DISTURBANCES: tuple[str, ...] = ("move_a_reaching", "steal_a", "move_b_carrying")
#: Each disturbance as a Disturbance message's (kind, target).
DISTURBANCE_KINDS: dict[str, tuple[DisturbanceKind, str]] = {
    "move_a_reaching": ("move_object", CUBE_A),
    "steal_a": ("steal", CUBE_A),
    "move_b_carrying": ("move_object", CUBE_B),
}


class DisturbanceConfig(BaseModel):
    """Where and when the reactive case moves the cubes (m, s).

    Random places are drawn uniformly in the box ``x_range`` x ``y_range``
    on the table, at least ``min_separation`` from the other cube, at least
    ``min_move`` from where the moved cube was, and with the cube's centre at
    least ``shelf_clearance`` outside the shelf stand's footprint (a cube
    pressed against the stand leaves no room for a finger beside it).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    reach_trigger: float = Field(default=0.08, gt=0)
    lift_trigger: float = Field(default=0.04, gt=0)
    x_range: tuple[float, float] = (-0.12, 0.06)
    y_range: tuple[float, float] = (-0.2, 0.3)
    min_separation: float = Field(default=0.12, gt=0)
    min_move: float = Field(default=0.08, ge=0)
    yaw_range: float = Field(default=0.3, ge=0)
    shelf_clearance: float = Field(default=0.07, ge=0)


@dataclass(frozen=True)
class CubeMove:
    """One decided move: put ``cube`` at (``xy``, ``z``) m with ``yaw`` rad, at rest."""

    name: str
    cube: str
    xy: tuple[float, float]
    z: float
    yaw: float

    def pose(self) -> Array:
        """Position and quaternion w x y z (7,) of the move."""
        return np.array([self.xy[0], self.xy[1], self.z, *yaw_quat(self.yaw)])


class CubeHand:
    """Decides the reactive case's three cube moves; places drawn from ``seed``.

    Call :meth:`decide` once per control step with the grasp point, both cube
    centres (3,) m and the observation; it returns the move to apply now (and
    advances ``stage``) or None.
    """

    def __init__(self, cfg: DisturbanceConfig, seed: int, scene: SceneConfig) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(10_000 + seed)
        self.table_z = scene.table_cube_z
        half = np.asarray(scene.shelf_size, float) / 2 + cfg.shelf_clearance
        centre = np.asarray(scene.shelf_xy, float)
        self._keep_out = (centre - half, centre + half)
        self.stage = 0
        self._a_rest_z: float | None = None

    def _draw(self, avoid: Array, old: Array) -> tuple[float, float]:
        c = self.cfg
        for _ in range(200):
            x = float(self.rng.uniform(*c.x_range))
            y = float(self.rng.uniform(*c.y_range))
            p = np.array([x, y])
            lo, hi = self._keep_out
            if np.all(p > lo) and np.all(p < hi):
                continue
            if (
                np.linalg.norm(p - avoid[:2]) >= c.min_separation
                and np.linalg.norm(p - old[:2]) >= c.min_move
            ):
                return x, y
        raise RuntimeError("no free place on the table for a disturbance")

    def _yaw(self) -> float:
        r = self.cfg.yaw_range
        return float(self.rng.uniform(-r, r)) if r > 0 else 0.0

    def decide(
        self, ee_pos: Array, cube_a: Array, cube_b: Array, obs: Mapping[str, int]
    ) -> CubeMove | None:
        """The move due now for grasp point ``ee_pos``, cube centres ``cube_a`` /
        ``cube_b`` (3,) m and observation ``obs``, or None."""
        a = np.asarray(cube_a, float)[:3]
        b = np.asarray(cube_b, float)[:3]
        if self._a_rest_z is None:
            self._a_rest_z = float(a[2])
        move: CubeMove | None = None
        if self.stage == 0 and obs["hold"] == 1:
            if float(np.linalg.norm(np.asarray(ee_pos, float) - a)) < self.cfg.reach_trigger:
                xy = self._draw(b, a)
                move = CubeMove("move_a_reaching", CUBE_A, xy, self.table_z, self._yaw())
        elif self.stage == 1 and obs["hold"] == 0:
            if a[2] - self._a_rest_z > self.cfg.lift_trigger:
                xy = self._draw(b, a)
                move = CubeMove("steal_a", CUBE_A, xy, self.table_z, self._yaw())
        elif self.stage == 2 and obs["hold"] == 0:
            if a[2] - self._a_rest_z > self.cfg.lift_trigger:
                xy = self._draw(a, b)
                move = CubeMove("move_b_carrying", CUBE_B, xy, self.table_z, self._yaw())
        if move is not None:
            self.stage += 1
        return move


def is_recovered(name: str, obs: Mapping[str, int]) -> bool:
    """Whether the task is back past the stage disturbance ``name`` undid, in ``obs``."""
    if name == "move_a_reaching":
        return obs["reach"] == 0
    if name == "steal_a":
        return obs["hold"] == 0 and obs["reach"] == 0
    if name == "move_b_carrying":
        return obs["preplace"] == 0 or obs["placed"] == 0
    raise KeyError(f"unknown disturbance {name!r}; known: {', '.join(DISTURBANCES)}")
