"""The pick-place reactive case's scripted hand (pure: no bus, no simulator).

:class:`CubeHand` decides three cube moves, each triggered by the state of the task and
placed from the episode seed; :class:`CubeHandScheduler` runs it on an episode's States
and Observations and turns each move into a Disturbance. Units: metres, radians. The
moves, their recovery and the scheduler: docs/scenarios.md, "Pick-place reactive hand".
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from ...core.numerics import norm
from ...schemas.messages import Disturbance, DisturbanceKind, Observation, State
from ..rotations import yaw_quat
from .observer import OBSERVATION_KEYS
from .scene import CUBE_A, CUBE_B, SceneConfig
from .world import EXTRA_CUBE_MOVES, EXTRA_REACTIVE, EXTRA_SEED, QPOS_CUBE_A, QPOS_CUBE_B

__all__ = [
    "DISTURBANCES",
    "DISTURBANCE_KINDS",
    "CubeHand",
    "CubeHandScheduler",
    "CubeMove",
    "DisturbanceConfig",
    "HandInputError",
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
            if norm(p - avoid[:2]) >= c.min_separation and norm(p - old[:2]) >= c.min_move:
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
            if float(norm(np.asarray(ee_pos, float) - a)) < self.cfg.reach_trigger:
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


_EE = "ee_pos"


class HandInputError(ValueError):
    """A State or Observation the hand cannot read (missing or malformed extras,
    short qpos, an observation without the pick-place factors)."""


def _scalar(state: State, name: str) -> float:
    value = state.extras.get(name)
    if value is None or value.shape != (1,) or not np.isfinite(value).all():
        raise HandInputError(f"pick-place state needs a finite (1,) extras[{name!r}]")
    return float(value[0])


def _key(sim_time: float) -> float:
    return round(sim_time, 6)


class CubeHandScheduler:
    """Decides the reactive case's cube moves from the stack's States and Observations.

    Feed it every State (:meth:`on_state`) and Observation
    (:meth:`on_observation`); each returns the disturbances to send now.

    Args:
        robot: robot namespace put in the disturbances.
        cfg: the hand's triggers and places (default: as in-process).
        scene: the pick-place scene (table height, shelf footprint).
        confirm_timeout: sim time to wait for a sent move to show, s.
        keep: States kept for pairing with late Observations.
    """

    def __init__(
        self,
        robot: str,
        cfg: DisturbanceConfig | None = None,
        scene: SceneConfig | None = None,
        *,
        confirm_timeout: float = 1.0,
        keep: int = 64,
    ) -> None:
        self.robot = robot
        self.cfg = cfg or DisturbanceConfig()
        self.scene = scene or SceneConfig()
        self.confirm_timeout = confirm_timeout
        self.keep = keep
        self.episode: int | None = None
        self.hand: CubeHand | None = None
        self._states: dict[float, State] = {}
        self._pending: deque[Observation] = deque()
        self._wait_moves: float | None = None
        self._wait_since = 0.0
        self.skipped = 0

    def _enter(self, state: State) -> None:
        """Start episode ``state.episode``: a fresh hand if it is a reactive one."""
        reactive = _scalar(state, EXTRA_REACTIVE) > 0.5
        seed = int(_scalar(state, EXTRA_SEED))
        self.episode = state.episode
        self.hand = CubeHand(self.cfg, seed, self.scene) if reactive else None
        self._states.clear()
        self._wait_moves = None

    def on_state(self, state: State) -> list[Disturbance]:
        """Remember ``state`` and return the moves of the Observations it completes.

        Raises:
            HandInputError: the state lacks the extras the hand reads.
        """
        if self.episode is not None and state.episode < self.episode:
            return []
        if state.qpos.shape[0] < QPOS_CUBE_B.stop:
            raise HandInputError(f"pick-place qpos needs {QPOS_CUBE_B.stop} values")
        if self.episode is None or state.episode > self.episode:
            self._enter(state)
        self._states[_key(state.sim_time)] = state
        while len(self._states) > self.keep:
            del self._states[min(self._states)]
        return self._drain()

    def on_observation(self, obs: Observation) -> list[Disturbance]:
        """Queue ``obs`` and return the moves due once it is paired with its State.

        Raises:
            HandInputError: ``obs`` lacks a pick-place factor.
        """
        missing = [k for k in OBSERVATION_KEYS if k not in obs.values]
        if missing:
            raise HandInputError(f"observation lacks the pick-place factors {missing}")
        if self.episode is not None and obs.episode < self.episode:
            return []
        self._pending.append(obs)
        return self._drain()

    def _drain(self) -> list[Disturbance]:
        out: list[Disturbance] = []
        while self._pending:
            obs = self._pending[0]
            if self.episode is None or obs.episode > self.episode:
                break  # its episode's first State has not come yet
            if obs.episode < self.episode:
                self._pending.popleft()
                continue
            state = self._states.get(_key(obs.sim_time))
            if state is None:
                if self._states and max(self._states) > _key(obs.sim_time):
                    self._pending.popleft()  # its State was skipped: newer ones came
                    self.skipped += 1
                    continue
                break
            self._pending.popleft()
            sent = self._step(state, obs)
            if sent is not None:
                out.append(sent)
        return out

    def _step(self, state: State, obs: Observation) -> Disturbance | None:
        if self.hand is None:
            return None
        moves = _scalar(state, EXTRA_CUBE_MOVES)
        if self._wait_moves is not None:
            shown = moves >= self._wait_moves
            if not shown and state.sim_time - self._wait_since <= self.confirm_timeout:
                return None
            self._wait_moves = None
        ee = state.extras.get(_EE)
        if ee is None or ee.shape != (3,):
            raise HandInputError(f"pick-place state needs a (3,) extras[{_EE!r}]")
        move = self.hand.decide(
            ee, state.qpos[QPOS_CUBE_A][:3], state.qpos[QPOS_CUBE_B][:3], obs.values
        )
        if move is None:
            return None
        self._wait_moves = moves + 1
        self._wait_since = state.sim_time
        kind, target = DISTURBANCE_KINDS[move.name]
        return Disturbance(
            sim_time=state.sim_time,
            robot=self.robot,
            kind=kind,
            target=target,
            pose=move.pose(),
        )
