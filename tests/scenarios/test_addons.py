"""The add-on protocols (scenarios/addons): a scenario has one by having its member, the
base gives none of them, and a scenario without one gets its users' fallback."""

from __future__ import annotations

import pytest
from m3p2i_aip.core.scenario import FieldError, Scenario
from m3p2i_aip.scenarios.addons import (
    PaperTable,
    SceneViewer,
    SpeedCases,
    WorldExport,
    export_world_of,
    scene_view_of,
    speed_cases_of,
    table_of,
)
from m3p2i_aip.scenarios.base import ScenarioBase
from m3p2i_aip.scenarios.registry import PAPER_TABLES, get_scenario
from m3p2i_aip.schemas import ResetRequest

from tests.scenarios.toy.scenario import ToyScenario

ADDONS = (PaperTable, SceneViewer, SpeedCases, WorldExport)


def test_the_base_gives_no_add_on_so_a_bundle_has_only_what_it_defines() -> None:
    members = {"table", "scene_view", "speed_cases", "export_world"}
    assert not members & set(dir(ScenarioBase))
    assert not members & set(dir(Scenario))
    toy = ToyScenario()
    assert isinstance(toy, Scenario)
    assert not any(isinstance(toy, addon) for addon in ADDONS)


@pytest.mark.parametrize("name", sorted(PAPER_TABLES.values()))
def test_a_scenario_of_the_paper_has_its_table_and_its_scene(name: str) -> None:
    scenario = get_scenario(name)
    assert isinstance(scenario, PaperTable) and isinstance(scenario, SceneViewer)
    table = table_of(scenario)
    assert table is scenario.table and table.paper, "the paper's numbers"


def test_the_fallbacks_of_a_scenario_without_add_ons() -> None:
    toy = ToyScenario()
    table = table_of(toy)
    assert table.cases == toy.cases and table.methods[0] == "aip" and not table.paper
    view = scene_view_of(toy)
    assert view.model.nq == toy.rollout_model.nq and view.model is not toy.rollout_model
    cases = speed_cases_of(toy)
    assert list(cases) == ["start"] and cases["start"].specs, "the planner's first plan"
    request = ResetRequest(scenario=toy.name, case=toy.default_case)
    with pytest.raises(FieldError) as err:
        export_world_of(toy, request)
    assert err.value.field == "scenario"
    with pytest.raises(FieldError) as bad:
        export_world_of(toy, request.model_copy(update={"case": "nowhere"}))
    assert bad.value.field == "case", "the request is checked before the refusal"
