"""What a pick-place episode reports: the place error, the grasp that carried the cube,
the reactive case's disturbances and whether each was recovered, and stick hits.

Fed the same in one process and over the stack (``EpisodeTracker``): every
Observation with its State, the controller's weight shares while a reach is
planned, and the cube moves applied.

- ``grasp``: the reach alternative (top / side) with the larger mean weight
  share over the last 0.4 s of reach iterations before the grasp that held the
  cube (the last hold transition); ``grasp_tilt``: |z| of the gripper's
  approach axis at that grasp (1 straight down, 0 horizontal).
- ``disturbances``: each cube move with its time, cube and place, ``recovered``
  once an Observation after it was applied (``cube_moves`` in the State) shows
  the stage it undid reached again.
- ``pos_error``: cube A against the on-top-of-B position in the final State
  (in-process after 0.3 s with the gripper open and the arm still: the released
  cube at rest on B; over the stack the State of success);
  ``pos_error_at_success`` at the moment of success.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ...core.numerics import norm
from ...core.types import CostSpec
from ...schemas.messages import Disturbance, State
from ..base import NoTracker
from .hand import DISTURBANCE_KINDS, is_recovered
from .world import EXTRA_CUBE_MOVES, EXTRA_PLACE_ERROR, EXTRA_PLACE_ORI_ERROR, EXTRA_STICK_HITS

__all__ = ["PickPlaceTracker", "grasp_from_shares"]

_TOP, _SIDE = "reach(grasp=top)", "reach(grasp=side)"
_KEEP = 64


def _key(sim_time: float) -> float:
    return round(sim_time, 6)


def grasp_from_shares(history: Sequence[Mapping[str, float]]) -> str | None:
    """The reach alternative with the larger mean weight share in ``history``."""
    top = [h.get(_TOP, 0.0) for h in history]
    side = [h.get(_SIDE, 0.0) for h in history]
    if not top and not side:
        return None
    return "top" if float(np.mean(top)) >= float(np.mean(side)) else "side"


def _extra(state: State, name: str) -> float:
    return float(np.asarray(state.extras[name]).reshape(-1)[0])


@dataclass
class _Event:
    index: int
    name: str
    time: float
    cube: str
    to: list[float]
    recovered: bool = False

    def to_json(self) -> dict[str, object]:
        return {
            "name": self.name,
            "time": round(self.time, 4),
            "cube": self.cube,
            "to": self.to,
            "recovered": self.recovered,
        }


class PickPlaceTracker(NoTracker):
    """Result fields of one pick-place episode (see the module docstring)."""

    def __init__(self, control_period: float) -> None:
        self.window = max(1, int(round(0.4 / control_period)))
        self.reaching = True
        self.shares: dict[float, dict[str, float]] = {}
        self.prev_hold = 1
        self.grasp: str | None = None
        self.grasp_tilt: float | None = None
        self.events: list[_Event] = []
        self._names = {v: k for k, v in DISTURBANCE_KINDS.items()}

    @property
    def wants_shares(self) -> bool:
        return self.reaching

    def on_plan(self, specs: Sequence[CostSpec]) -> None:
        self.reaching = any(s.action == "reach" for s in specs)

    def on_shares(self, sim_time: float, shares: Mapping[str, float]) -> None:
        if not any(k.startswith("reach") for k in shares):
            return
        self.shares[_key(sim_time)] = dict(shares)
        while len(self.shares) > _KEEP:
            del self.shares[min(self.shares)]

    def on_disturbance(self, disturbance: Disturbance) -> None:
        name = self._names.get(
            (disturbance.kind, disturbance.target), f"{disturbance.kind}:{disturbance.target}"
        )
        pose = disturbance.pose
        to = [] if pose is None else [round(float(v), 4) for v in pose[:3]]
        self.events.append(
            _Event(len(self.events), name, disturbance.sim_time, disturbance.target, to)
        )

    def on_observation(self, state: State, obs: Mapping[str, int]) -> None:
        hold = obs.get("hold", 1)
        if hold == 0 and self.prev_hold == 1:
            t = _key(state.sim_time)
            before = [self.shares[k] for k in sorted(self.shares) if k < t]
            self.grasp = grasp_from_shares(before[-self.window :])
            z = np.asarray(state.extras.get("ee_zaxis", np.full(3, np.nan)), dtype=np.float64)
            self.grasp_tilt = round(float(abs(z[2]) / max(float(norm(z)), 1e-9)), 4)
        self.prev_hold = hold
        moves = _extra(state, EXTRA_CUBE_MOVES) if EXTRA_CUBE_MOVES in state.extras else 0.0
        for ev in self.events:
            if not ev.recovered and moves >= ev.index + 1:
                try:
                    ev.recovered = is_recovered(ev.name, obs)
                except KeyError:
                    pass

    def result(self, success: State, final: State) -> dict[str, object]:
        events = [ev.to_json() for ev in self.events]
        return {
            "pos_error": round(_extra(final, EXTRA_PLACE_ERROR), 5),
            "pos_error_at_success": round(_extra(success, EXTRA_PLACE_ERROR), 5),
            "ori_error": round(_extra(final, EXTRA_PLACE_ORI_ERROR), 5),
            "collisions": int(_extra(final, EXTRA_STICK_HITS)),
            "recoveries": sum(1 for e in events if e["recovered"]),
            "disturbances": events,
            "grasp": self.grasp,
            "grasp_tilt": self.grasp_tilt,
        }
