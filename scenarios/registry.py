"""The scenario registry: the one table of scenario names.

A built-in bundle is one line of :data:`BUILTIN` (``name -> "module:Class"``).
Another package adds its bundles under the entry-point group
``m3p2i.scenarios`` (``name = "pkg.module:Class"``); a bundle in a plain module
(a user's, a test's) is named by the environment variable ``M3P2I_SCENARIOS``
(``[name=]module:Class``, comma-separated), which the processes of a stack
inherit. A bundle's module is imported on first use. Unknown names raise
:class:`UnknownScenarioError` with the list of known ones; a class that is not
a :class:`~m3p2i_aip.core.scenario.Scenario` is refused when it is loaded.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping
from importlib.metadata import entry_points

from ..core.scenario import Scenario

__all__ = [
    "BUILTIN",
    "DEFAULT_SCENARIO",
    "ENTRY_POINT_GROUP",
    "ENV_VAR",
    "PAPER_TABLES",
    "ScenarioLoadError",
    "UnknownScenarioError",
    "get_scenario",
    "scenario_names",
]

BUILTIN: dict[str, str] = {
    "push-pull": "m3p2i_aip.scenarios.push_pull.scenario:PushPullScenario",
    "pick-place": "m3p2i_aip.scenarios.pick_place.scenario:PickPlaceScenario",
}
#: The scenario a command runs when none is named (the paper's first task).
DEFAULT_SCENARIO = "push-pull"
#: ``bench table1`` / ``table2``: the paper's tables, each a scenario's.
PAPER_TABLES = {"table1": "push-pull", "table2": "pick-place"}
ENTRY_POINT_GROUP = "m3p2i.scenarios"
ENV_VAR = "M3P2I_SCENARIOS"


class UnknownScenarioError(KeyError):
    """Raised with the list of known scenario names."""

    def __init__(self, name: str, known: list[str]) -> None:
        super().__init__(f"unknown scenario {name!r}; known: {', '.join(known)}")
        self.name = name

    def __str__(self) -> str:
        return str(self.args[0])


class ScenarioLoadError(ImportError):
    """A registered scenario that cannot be loaded (missing module, not a Scenario)."""


def _load(target: str) -> type:
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise ScenarioLoadError(f"{target!r}: expected module:Class")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ScenarioLoadError(f"{target!r}: {exc}") from None
    if not isinstance(obj, type):
        raise ScenarioLoadError(f"{target!r} is not a class")
    return obj


def _table() -> dict[str, str]:
    """Every registered name -> its ``module:Class`` (built-ins, entry points, environment)."""
    table = dict(BUILTIN)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        table.setdefault(ep.name, ep.value)
    for entry in filter(None, (e.strip() for e in os.environ.get(ENV_VAR, "").split(","))):
        name, sep, target = entry.partition("=")
        if not sep:
            target = entry
            name = str(getattr(_load(target), "name", ""))
            if not name:
                raise ScenarioLoadError(f"{ENV_VAR}: {target!r} has no `name`")
        table[name.strip()] = target.strip()
    return table


def scenario_names() -> list[str]:
    """The registered scenario names, sorted."""
    return sorted(_table())


def get_scenario(name: str, config: Mapping[str, object] | None = None) -> Scenario:
    """A fresh bundle of scenario ``name``, with ``config`` merged into its defaults.

    Raises:
        UnknownScenarioError: no scenario of that name (the message lists them).
        ScenarioLoadError: it is registered but cannot be loaded.
        pydantic.ValidationError / ValueError: ``config`` is not valid for it.
    """
    table = _table()
    if name not in table:
        raise UnknownScenarioError(name, sorted(table))
    bundle = _load(table[name])()
    if not isinstance(bundle, Scenario):
        raise ScenarioLoadError(f"{table[name]!r} does not implement the Scenario contract")
    return bundle.with_config(config) if config else bundle
