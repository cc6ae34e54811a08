"""A scenario from the command line: its name, its observer thresholds and config overrides.

Shared by ``run``, ``up``, ``serve`` and the benchmarks: the scenario's own
models add flags (its episode options, e.g. push-pull's ``--robot X,Y`` or
pick-place's ``--stick``; its observer thresholds, e.g. ``--delta``), and the
values come back as a configured bundle and the episode options of a
``ResetRequest``. Every error names the flag.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from pydantic import BaseModel, JsonValue, ValidationError

from ..core.scenario import FieldError, Scenario
from ..scenarios.base import merge_config
from ..scenarios.registry import (
    ScenarioLoadError,
    UnknownScenarioError,
    get_scenario,
    scenario_names,
)
from .errors import UsageError
from .flags import add_model_flags, flag_of, values_from_flags

__all__ = [
    "ScenarioFlags",
    "ScenarioValues",
    "add_scenario_flags",
    "configured",
    "known_scenario",
    "scenario_from_argv",
]


def known_scenario(name: str) -> Scenario:
    """The default bundle of ``name``; :class:`UsageError` naming ``scenario`` otherwise."""
    try:
        return get_scenario(name)
    except UnknownScenarioError as exc:
        raise UsageError("scenario", str(exc)) from None
    except ScenarioLoadError as exc:
        raise UsageError("scenario", f"cannot load {name!r}: {exc}") from None


def scenario_from_argv(argv: Sequence[str], index: int) -> str | None:
    """The positional scenario name at ``argv[index]``, if there is one."""
    if len(argv) > index and not argv[index].startswith("-"):
        return argv[index]
    return None


@dataclass(frozen=True)
class ScenarioValues:
    """What a scenario's flags said: the scenario configured with the observer thresholds,
    the episode options (checked by the scenario's model) and the thresholds by field."""

    scenario: Scenario
    episode: Mapping[str, JsonValue]
    observer: Mapping[str, object]

    def observer_argv(self) -> tuple[str, ...]:
        """The threshold flags again, for an observer process (``--delta 0.1``, ``--no-x``)."""
        out: list[str] = []
        for name, value in self.observer.items():
            flag = flag_of(name)
            if isinstance(value, bool):
                out.append(flag if value else "--no-" + flag[2:])
            else:
                out += [flag, str(value)]
        return tuple(out)


def _overrides(observer: Mapping[str, object]) -> dict[str, object]:
    """``{"observer": {...}}`` of the thresholds (or {})."""
    return {"observer": dict(observer)} if observer else {}


@dataclass
class ScenarioFlags:
    """The flags a scenario added to a parser: episode options and observer thresholds."""

    scenario: Scenario
    episode: list[str] = field(default_factory=list)
    observer: list[str] = field(default_factory=list)

    @property
    def observer_model(self) -> type[BaseModel]:
        return type(self.scenario.cfg.observer)

    def episode_options(self, ns: argparse.Namespace) -> dict[str, JsonValue]:
        """The episode options set on the command line, checked by the scenario's model."""
        model = self.scenario.options_model
        values = values_from_flags(model, ns, self.episode)
        try:
            model.model_validate(values)
        except ValidationError as exc:
            err = exc.errors()[0]
            name = str(err["loc"][0]) if err["loc"] else ""
            info = model.model_fields.get(name)
            raise UsageError(flag_of(name, info), str(err["msg"])) from None
        return values

    def observer_values(self, ns: argparse.Namespace) -> dict[str, object]:
        """The observer thresholds set on the command line, by field."""
        return values_from_flags(self.observer_model, ns, self.observer)

    def observer_overrides(self, ns: argparse.Namespace) -> dict[str, object]:
        """``{"observer": {...}}`` of the thresholds set on the command line (or {})."""
        return _overrides(self.observer_values(ns))

    def read(self, ns: argparse.Namespace) -> ScenarioValues:
        """Every value of the scenario's flags, read once and checked: the thresholds first
        (through the scenario's config), then the episode options."""
        observer = self.observer_values(ns)
        scenario = configured(self.scenario, _overrides(observer), observer_flags=self.observer)
        return ScenarioValues(scenario, self.episode_options(ns), observer)


def add_scenario_flags(
    parser: argparse.ArgumentParser,
    scenario: Scenario,
    *,
    episode: bool = True,
    observer: bool = True,
) -> ScenarioFlags:
    """Add the scenario's episode-option and observer-threshold flags to ``parser``
    (flags the parser already has are left out)."""
    out = ScenarioFlags(scenario)
    if episode:
        out.episode = add_model_flags(
            parser, scenario.options_model, title=f"{scenario.name} episode options"
        )
    if observer:
        out.observer = add_model_flags(
            parser, type(scenario.cfg.observer), title=f"{scenario.name} observer thresholds"
        )
    return out


def configured(
    scenario: Scenario,
    overrides: Mapping[str, object] | None = None,
    config_json: str | None = None,
    *,
    observer_flags: Sequence[str] = (),
) -> Scenario:
    """``scenario`` with the observer flags' ``overrides`` and the JSON object
    ``config_json`` (``--scenario-config``) merged into its config.

    :class:`UsageError` naming the observer flag, or ``scenario-config`` and the
    field, for a value the scenario's config refuses.
    """
    over: dict[str, object] = dict(overrides or {})
    from_json: dict[str, object] = {}
    if config_json is not None:
        try:
            parsed = json.loads(config_json)
        except json.JSONDecodeError as exc:
            raise UsageError("scenario-config", f"not JSON ({exc})") from None
        if not isinstance(parsed, dict):
            raise UsageError("scenario-config", "expected a JSON object")
        from_json = parsed
    if not over and not from_json:
        return scenario
    try:
        return scenario.with_config(merge_config(over, from_json))
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = [str(p) for p in err["loc"]]
        if loc[:1] == ["observer"] and len(loc) > 1 and loc[1] in observer_flags:
            raise UsageError(flag_of(loc[1]), str(err["msg"])) from None
        raise UsageError("scenario-config", f"{'.'.join(loc)}: {err['msg']}") from None
    except (FieldError, ValueError) as exc:
        raise UsageError("scenario-config", str(exc)) from None


def scenario_help() -> str:
    """``known: a, b`` for help texts."""
    return "scenario: " + " | ".join(scenario_names())
