"""What a push-pull episode reports: the box's errors against the goal, contacts with the
moving obstacle, and whether something left the arena (which ends the episode)."""

from __future__ import annotations

import numpy as np

from ...core.numerics import norm
from ...schemas.messages import State
from ..base import NoTracker
from .config import ArenaConfig
from .observer import goal_errors


class PushPullTracker(NoTracker):
    """Result fields of one push-pull episode.

    ``pos_error`` (m) and ``ori_error`` (phi) of the box against the goal and
    ``collisions`` (1 if the robot ever touched the moving obstacle), from the
    final State; ``left_arena`` once the robot or the box is outside the walls
    (a State of the episode shows it, and the episode ends there).
    """

    def __init__(self, arena: ArenaConfig) -> None:
        self.limit = arena.wall_inner + 0.05
        self.left = False

    def abort(self, state: State) -> str | None:
        robot, box = state.qpos[0:2], state.qpos[2:4]
        if np.all(np.abs(robot) < self.limit) and np.all(np.abs(box) < self.limit):
            return None
        self.left = True
        return "the robot or the box left the arena"

    def result(self, success: State, final: State) -> dict[str, object]:
        box = np.asarray(final.extras["box_pose"])
        err = goal_errors(box[:3], box[3:7], np.asarray(final.extras["goal"]))
        contacts = float(np.asarray(final.extras.get("contacts", np.zeros(1))).reshape(-1)[0])
        return {
            "pos_error": round(err.pos, 5),
            "ori_error": round(err.ori, 5),
            "collisions": int(contacts > 0),
            "left_arena": self.left,
        }


def status(state: State) -> str:
    """``box=(x, y) dist=<box to goal> m`` of a State."""
    box = np.asarray(state.extras["box_pose"])
    goal = np.asarray(state.extras["goal"])
    dist = float(norm(box[:2] - goal[:2]))
    return f"box=({box[0]:+.2f},{box[1]:+.2f}) dist={dist:.3f} m"
