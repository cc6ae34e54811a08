"""The cost-weight table of docs/scenarios.md, made from the scenarios' weight models.

A scenario's cost weights are the ``weights`` field of its config (a pydantic model);
every field of it has a description: what it weighs, its unit, and where its value
comes from (the paper, the reference implementation or ours). ``python -m
m3p2i_aip.scenarios.weights_doc`` writes the table into the page, ``--check`` only
compares (tests/scenarios/test_weights_doc.py does both checks).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel

from ..core.scenario import Scenario
from .registry import BUILTIN, get_scenario

__all__ = [
    "BEGIN",
    "END",
    "PAGE",
    "SOURCES",
    "WEIGHTS_FIELD",
    "WeightRow",
    "main",
    "render_table",
    "splice",
    "undescribed",
    "weight_model",
    "weight_rows",
]

#: The config field that holds a scenario's cost weights.
WEIGHTS_FIELD = "weights"
#: A description says where its value comes from with one of these words.
SOURCES = ("paper", "reference", "ours")
#: The markers of the generated table in the page.
BEGIN, END = "<!-- cost weights: begin -->", "<!-- cost weights: end -->"
#: The page the table is in.
PAGE = Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"


@dataclass(frozen=True)
class WeightRow:
    """One weight of one scenario: its field name, default and description."""

    scenario: str
    field: str
    default: object
    description: str | None


def weight_model(scenario: Scenario) -> BaseModel | None:
    """The cost weights of ``scenario``'s config (its ``weights`` field), or None."""
    value = dict(scenario.cfg).get(WEIGHTS_FIELD)
    return value if isinstance(value, BaseModel) else None


def weight_rows(scenario: Scenario) -> list[WeightRow]:
    """Every field of ``scenario``'s weights, in declaration order, with the value of the
    scenario's config (empty without a weights model)."""
    model = weight_model(scenario)
    if model is None:
        return []
    values = dict(model)
    return [
        WeightRow(scenario.name, name, values[name], info.description)
        for name, info in type(model).model_fields.items()
    ]


def undescribed(scenario: Scenario) -> list[str]:
    """The weight fields of ``scenario`` without a description, or whose description
    does not say where the value comes from (one of :data:`SOURCES`), each with why."""
    out = []
    for row in weight_rows(scenario):
        text = (row.description or "").strip()
        if not text:
            out.append(f"{row.field}: no description")
        elif not any(word in text.lower() for word in SOURCES):
            out.append(f"{row.field}: says not where from ({', '.join(SOURCES)})")
    return out


def _value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple | list):
        return "(" + ", ".join(_value(v) for v in value) + ")"
    return str(value)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_table(names: Sequence[str] | None = None) -> str:
    """The markdown table of the weights of scenarios ``names`` (default: the built-in
    ones, sorted): scenario, field, default, description."""
    rows = [
        row
        for name in (sorted(BUILTIN) if names is None else names)
        for row in weight_rows(get_scenario(name))
    ]
    lines = ["| scenario | field | default | description |", "|---|---|---|---|"]
    lines += [
        f"| {r.scenario} | `{r.field}` | {_cell(_value(r.default))} | "
        f"{_cell(r.description or '')} |"
        for r in rows
    ]
    return "\n".join(lines) + "\n"


def splice(text: str, table: str) -> str:
    """``text`` with ``table`` between :data:`BEGIN` and :data:`END` (ValueError if the
    markers are missing)."""
    if BEGIN not in text or END not in text.split(BEGIN, 1)[1]:
        raise ValueError(f"the page has no {BEGIN} ... {END} section")
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    return f"{head}{BEGIN}\n{table}{END}{tail}"


def main(argv: Sequence[str] | None = None) -> int:
    """Write the table into the page (``--check``: exit 1 if it is not current)."""
    parser = argparse.ArgumentParser(prog="python -m m3p2i_aip.scenarios.weights_doc")
    parser.add_argument("page", nargs="?", type=Path, default=PAGE)
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args(argv)
    text = args.page.read_text()
    new = splice(text, render_table())
    if args.check:
        if new != text:
            sys.stderr.write(f"{args.page}: the cost-weight table is not current\n")
            return 1
        return 0
    if new != text:
        args.page.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
