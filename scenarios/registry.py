"""The scenario registry: one name per bundle; unknown names fail loudly."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

SCENARIOS: dict[str, Callable[[], Any]] = {}


def _push_pull() -> Any:
    from .push_pull.scenario import PushPullScenario

    return PushPullScenario()


def _pick_place() -> Any:
    from .pick_place.scenario import PickPlaceScenario

    return PickPlaceScenario()


SCENARIOS["push-pull"] = _push_pull
SCENARIOS["pick-place"] = _pick_place


class UnknownScenarioError(KeyError):
    """Raised with the list of known scenario names."""

    def __init__(self, name: str) -> None:
        super().__init__(f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}")
        self.name = name

    def __str__(self) -> str:
        return str(self.args[0])


def scenario_names() -> list[str]:
    return sorted(SCENARIOS)


def get_scenario(name: str) -> Any:
    """A fresh scenario bundle object for ``name`` (default configuration)."""
    try:
        factory = SCENARIOS[name]
    except KeyError:
        raise UnknownScenarioError(name) from None
    return factory()
