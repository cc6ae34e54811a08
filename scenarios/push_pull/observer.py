"""The push-pull goal observer (paper: o^(goal) = 0 iff |p_G - p_O| <= delta).

``observe_goal`` reads the box's errors against the goal; :class:`PushPullStateObserver`
takes them from a State (the box pose in ``qpos[2:9]``, the goal in ``extras["goal"]``)
and passes the goal on to the planner, whose push and pull take it as a parameter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ...core.numerics import norm
from ...core.scenario import StateObservationError
from ...core.types import Array
from ...schemas.messages import State
from .geometry import phi_axes, quat_to_mat, yaw_mat


class GoalObserverConfig(BaseModel):
    """delta: position threshold (m); ori_threshold: bound on phi (in [0, 2]; the check
    cannot be switched off, use 2 to accept any orientation)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    delta: float = Field(
        default=0.15, gt=0, le=10.0, description="box-goal distance of 'at goal', m"
    )
    ori_threshold: float = Field(
        default=0.1,
        gt=0,
        le=2.0,
        description="bound on the orientation error phi of 'at goal' (0..2; the paper has none)",
    )


@dataclass(frozen=True)
class GoalErrors:
    """pos: |p_G - p_O| in the plane (m); ori: phi between box and goal frames."""

    pos: float
    ori: float


def goal_errors(box_pos: Array, box_quat: Array, goal: Array, goal_yaw: float = 0.0) -> GoalErrors:
    """Errors of the box pose (pos (3,), quat (4,) w x y z) against the goal (x, y)."""
    pos = float(norm(np.asarray(box_pos)[:2] - np.asarray(goal)[:2]))
    ori = float(phi_axes(quat_to_mat(np.asarray(box_quat)), yaw_mat(goal_yaw)))
    return GoalErrors(pos=pos, ori=ori)


def observe_goal(errors: GoalErrors, cfg: GoalObserverConfig) -> dict[str, int]:
    """Symbolic observation {"goal": 0} at the goal (within delta and ori bound), else 1."""
    at_goal = errors.pos <= cfg.delta and errors.ori <= cfg.ori_threshold
    return {"goal": 0 if at_goal else 1}


class PushPullStateObserver:
    """o^(goal) of a State: ``{"goal": 0}`` when the box is within ``delta`` m of the goal
    and its orientation error within ``ori_threshold``, else ``{"goal": 1}``."""

    def __init__(self, config: GoalObserverConfig) -> None:
        self.config = config

    def __call__(self, state: State) -> dict[str, int]:
        """The goal observation of ``state``; :class:`StateObservationError` names what is wrong."""
        if state.qpos.shape != (9,):
            raise StateObservationError(
                f"push-pull qpos must have shape (9,), got {state.qpos.shape}"
            )
        goal = state.extras.get("goal")
        if goal is None:
            raise StateObservationError("push-pull state lacks extras['goal']")
        if goal.shape not in ((2,), (3,)):
            raise StateObservationError(f"extras['goal'] must have shape (2,), got {goal.shape}")
        quat = state.qpos[5:9]
        if not float(norm(quat)) > 1e-9:
            raise StateObservationError("box quaternion qpos[5:9] is zero")
        errors = goal_errors(state.qpos[2:5], quat / norm(quat), goal[:2])
        return observe_goal(errors, self.config)

    def planner_extras(self, state: State) -> dict[str, Array]:
        """``{"goal": (2,)}`` m, for the actions ``push(obj, goal)`` / ``pull(obj, goal)``."""
        return {"goal": state.extras["goal"][:2]}
