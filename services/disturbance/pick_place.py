"""The pick-place reactive hand on the bus: States + Observations in, Disturbances out.

:class:`CubeHandScheduler` runs :class:`~.cube_hand.CubeHand` (the hand of the
in-process loop) on the stack's messages. It pairs every Observation with
the State it was computed from (same episode and sim time) and feeds the
hand the grasp point (``extras["ee_pos"]``), both cube positions (from
``qpos``, as the in-process hand reads the world) and the observation. A
decided move becomes a ``Disturbance`` (``move_object`` / ``steal`` of
``cube_a`` / ``cube_b`` with the 7-number pose).

Episodes: the hand runs only in episodes whose States say ``reactive`` (the
bridge sets ``extras["reactive"] = 1`` in the ``reactive`` case) and is seeded
with ``extras["episode_seed"]``, so the same case and seed move the cubes to
the same places as ``m3p2i run pick-place``.

After sending a move the hand waits until a State shows it applied
(``extras["cube_moves"]`` counts the bridge's cube moves): the States already
on their way still show the cube where it was, and the next trigger (cube A
lifted in the hand) would otherwise fire on them at once. If no State shows
the move within ``confirm_timeout`` s of sim time (the bridge refused it), the
hand goes on.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ...scenarios.pick_place.observer import OBSERVATION_KEYS
from ...scenarios.pick_place.scene import SceneConfig
from ...schemas.messages import Disturbance, Observation, State
from ..bridge.sim_pick_place import (
    EXTRA_CUBE_MOVES,
    EXTRA_REACTIVE,
    EXTRA_SEED,
    QPOS_CUBE_A,
    QPOS_CUBE_B,
)
from .cube_hand import DISTURBANCE_KINDS, CubeHand, DisturbanceConfig

__all__ = ["CubeHandScheduler", "HandInputError"]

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
