"""The disturbance service: scripted (by sim time or observation) and on-demand disturbances."""

from .node import DisturbanceNode
from .script import (
    TARGETS,
    DisturbanceScheduler,
    DisturbanceScript,
    ScriptedDisturbance,
    ScriptError,
    check_disturbance,
    random_free_box_place,
)

__all__ = [
    "TARGETS",
    "DisturbanceNode",
    "DisturbanceScheduler",
    "DisturbanceScript",
    "ScriptError",
    "ScriptedDisturbance",
    "check_disturbance",
    "random_free_box_place",
]
