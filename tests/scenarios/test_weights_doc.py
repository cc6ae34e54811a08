"""Every cost weight of every registered scenario is described, and docs/scenarios.md's
table of them is what ``scenarios/weights_doc.py`` makes of the models now."""

from __future__ import annotations

from pathlib import Path

import pytest
from m3p2i_aip.scenarios.registry import BUILTIN, get_scenario, scenario_names
from m3p2i_aip.scenarios.weights_doc import (
    BEGIN,
    END,
    PAGE,
    main,
    render_table,
    splice,
    undescribed,
    weight_model,
)


@pytest.mark.parametrize("name", scenario_names())
def test_every_weight_says_what_it_weighs_and_where_it_comes_from(name: str) -> None:
    scenario = get_scenario(name)
    if weight_model(scenario) is None:
        pytest.skip(f"{name} has no cost-weight model (config field `weights`)")
    assert undescribed(scenario) == []


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_every_built_in_scenario_has_its_weights_in_the_table(name: str) -> None:
    model = weight_model(get_scenario(name))
    assert model is not None, f"{name}: no `weights` in its config"
    table = render_table([name])
    for field in type(model).model_fields:
        assert f"| {name} | `{field}` |" in table


def test_the_page_holds_the_current_table() -> None:
    text = PAGE.read_text()
    assert splice(text, render_table()) == text, (
        "docs/scenarios.md's cost-weight table is not current: "
        "python -m m3p2i_aip.scenarios.weights_doc"
    )
    assert main(["--check"]) == 0


def test_the_table_goes_between_the_markers_and_nothing_else_changes(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text(f"# Scenarios\n\nprose\n\n{BEGIN}\nstale table\n{END}\n\n## After\n")
    assert main([str(page), "--check"]) == 1
    assert main([str(page)]) == 0
    text = page.read_text()
    assert text.startswith("# Scenarios\n\nprose\n\n" + BEGIN + "\n| scenario |")
    assert text.endswith(f"{END}\n\n## After\n") and "stale table" not in text
    assert main([str(page), "--check"]) == 0
    with pytest.raises(ValueError, match="cost weights"):
        splice("no markers", "table")
