"""State -> symbolic observation, per scenario (pure: no bus, no simulator).

A state observer reads a :class:`~m3p2i_aip.schemas.messages.State` and returns
the scenario's symbolic observation (``{factor: index}``), or raises
:class:`StateObservationError` for a state it cannot interpret; its
``planner_extras`` are the continuous values the planner's actions take as
parameters (push-pull: the goal), carried in the Observation so that the
planner does not receive the States. Scenarios register a factory in
:data:`STATE_OBSERVERS`; unknown names fail loudly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ...scenarios.push_pull.observer import GoalObserverConfig, goal_errors, observe_goal
from ...schemas.messages import State

__all__ = [
    "STATE_OBSERVERS",
    "ObserverConfig",
    "PushPullStateObserver",
    "StateObservationError",
    "StateObserver",
    "make_state_observer",
]


class StateObservationError(ValueError):
    """A State the observer cannot interpret (wrong shapes, missing extras, ...)."""


class ObserverConfig(BaseModel):
    """Options of the observer.

    Attributes:
        scenario: scenario name (a key of :data:`STATE_OBSERVERS`).
        delta: push-pull: box-goal distance below which the box is at the goal, m.
        ori_threshold: push-pull: bound on the orientation error phi (in [0, 2]).

    Pick-place takes its thresholds from the scenario (``PickPlaceConfig().observer``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: str = "push-pull"
    delta: float = Field(default=0.15, gt=0.0, le=10.0)
    ori_threshold: float = Field(default=0.1, gt=0.0, le=2.0)


class StateObserver(Protocol):
    """Maps a State to a symbolic observation."""

    def __call__(self, state: State) -> dict[str, int]:
        """``{factor: observation index}``; raises :class:`StateObservationError`."""
        ...

    def planner_extras(self, state: State) -> dict[str, np.ndarray]:
        """The extras of ``state`` (already observed) the planner needs, e.g. ``goal`` (2,) m."""
        ...


class PushPullStateObserver:
    """o^(goal) from the box pose in ``qpos[2:9]`` and the goal in ``extras["goal"]``.

    ``{"goal": 0}`` when the box is within ``delta`` m of the goal and its
    orientation error is within ``ori_threshold``, else ``{"goal": 1}``. The
    goal's ``(2,)`` position is passed on to the planner (``planner_extras``).
    """

    def __init__(self, config: ObserverConfig) -> None:
        self.config = GoalObserverConfig(delta=config.delta, ori_threshold=config.ori_threshold)

    def __call__(self, state: State) -> dict[str, int]:
        """The goal observation of ``state``."""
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
        if not float(np.linalg.norm(quat)) > 1e-9:
            raise StateObservationError("box quaternion qpos[5:9] is zero")
        errors = goal_errors(state.qpos[2:5], quat / np.linalg.norm(quat), goal[:2])
        return observe_goal(errors, self.config)

    def planner_extras(self, state: State) -> dict[str, np.ndarray]:
        """``{"goal": (2,)}`` m, for the actions ``push(obj, goal)`` / ``pull(obj, goal)``."""
        return {"goal": state.extras["goal"][:2]}


def _pick_place(config: ObserverConfig) -> StateObserver:
    """The pick-place observer (its module imports the scenario bundle: loaded on use)."""
    from .pick_place import PickPlaceStateObserver

    return PickPlaceStateObserver(config)


#: Scenario name -> factory of its state observer.
STATE_OBSERVERS: dict[str, Callable[[ObserverConfig], StateObserver]] = {
    "push-pull": PushPullStateObserver,
    "pick-place": _pick_place,
}


def make_state_observer(config: ObserverConfig) -> StateObserver:
    """The state observer of ``config.scenario``; ``ValueError`` lists the known names."""
    try:
        factory = STATE_OBSERVERS[config.scenario]
    except KeyError:
        known = ", ".join(sorted(STATE_OBSERVERS))
        raise ValueError(
            f"no state observer for scenario {config.scenario!r}; known: {known}"
        ) from None
    return factory(config)
