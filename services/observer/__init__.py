"""The observer service: continuous State -> symbolic Observation per scenario."""

from .core import (
    STATE_OBSERVERS,
    ObserverConfig,
    PushPullStateObserver,
    StateObservationError,
    StateObserver,
    make_state_observer,
)
from .node import ObserverNode

__all__ = [
    "STATE_OBSERVERS",
    "ObserverConfig",
    "ObserverNode",
    "PushPullStateObserver",
    "StateObservationError",
    "StateObserver",
    "make_state_observer",
]
