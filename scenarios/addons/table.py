"""The results-table add-on: a scenario's table beside the paper's (``bench table1`` /
``table2`` / ``table``), and the default table of a scenario without one."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

from ...core.scenario import Scenario

__all__ = ["Column", "PaperTable", "TableSpec", "table_of"]


@dataclass(frozen=True)
class Column:
    """One column of a scenario's results table.

    field: the result field; agg: ``mean_std`` (mean (std) over all trials),
    ``mean_std_ok`` (over the successful ones), ``sum``, ``count`` (trials
    whose field equals ``value``) or ``count_ok`` (successful trials whose field
    equals ``value``); label: the column's heading.
    """

    label: str
    field: str
    agg: Literal["mean_std", "mean_std_ok", "sum", "count", "count_ok"] = "mean_std"
    value: object = None


@dataclass(frozen=True)
class TableSpec:
    """A scenario's results table beside the paper's.

    paper: ``(case, method) -> {column label: the paper's entry}``; ``paper_method``
    maps one of our methods to the paper's (``aip`` is the paper's multi-modal);
    ``paper_columns`` maps a paper entry not named like one of our columns to the
    column it is a value of (Table II: ``RL`` -> ``pos error``), for the figures.
    """

    title: str
    cases: tuple[str, ...]
    methods: tuple[str, ...]
    default_cases: tuple[str, ...]
    default_methods: tuple[str, ...]
    trials: int
    columns: tuple[Column, ...]
    paper: Mapping[tuple[str, str], Mapping[str, str]] = field(default_factory=dict)
    paper_method: Mapping[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    paper_columns: Mapping[str, str] = field(default_factory=dict)


@runtime_checkable
class PaperTable(Protocol):
    """A scenario with its own results table (the paper's cases, columns and numbers)."""

    @property
    def table(self) -> TableSpec: ...


def table_of(scenario: Scenario) -> TableSpec:
    """``scenario``'s table; without one, success and time per case for the planner and
    every fixed plan, 20 trials."""
    if isinstance(scenario, PaperTable):
        return scenario.table
    methods = ("aip", *scenario.fixed_plans)
    return TableSpec(
        title=scenario.name,
        cases=scenario.cases,
        methods=methods,
        default_cases=scenario.cases,
        default_methods=methods,
        trials=20,
        columns=(Column("time s", "time", "mean_std_ok"),),
    )
