"""The disturbance service: scripted (by sim time or observation) and on-demand disturbances.

The pure parts (scripts, the pick-place reactive hand) import without the
bus; :class:`DisturbanceNode` is loaded on first use, so that the in-process
pick-place loop, which runs the same hand, does not pull in the transport.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .cube_hand import DISTURBANCES, CubeHand, CubeMove, DisturbanceConfig, is_recovered
from .script import (
    TARGETS,
    DisturbanceScheduler,
    DisturbanceScript,
    ScriptedDisturbance,
    ScriptError,
    check_disturbance,
    random_free_box_place,
)

if TYPE_CHECKING:
    from .node import DisturbanceNode

__all__ = [
    "DISTURBANCES",
    "TARGETS",
    "CubeHand",
    "CubeMove",
    "DisturbanceConfig",
    "DisturbanceNode",
    "DisturbanceScheduler",
    "DisturbanceScript",
    "ScriptError",
    "ScriptedDisturbance",
    "check_disturbance",
    "is_recovered",
    "random_free_box_place",
]


def __getattr__(name: str) -> Any:
    if name == "DisturbanceNode":
        from .node import DisturbanceNode

        return DisturbanceNode
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
