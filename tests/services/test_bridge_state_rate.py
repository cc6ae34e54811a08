"""The sim bridge publishes at its scenario's State rate unless ``--state-rate`` says
otherwise (pick-place 50 Hz, push-pull 100 Hz)."""

from __future__ import annotations

import pytest
from m3p2i_aip.scenarios.registry import get_scenario
from m3p2i_aip.services.manifest import BridgeOptions, Inputs, _bridge_config


@pytest.mark.parametrize(
    ("scenario", "given", "rate"),
    [("pick-place", None, 50.0), ("push-pull", None, 100.0), ("pick-place", 200.0, 200.0)],
)
def test_the_state_rate_is_the_scenarios_unless_given(scenario, given, rate) -> None:
    opts = BridgeOptions(scenario=scenario, state_rate=given)
    inputs = Inputs(options=opts, scenario=get_scenario(scenario), episode={})
    config = _bridge_config(inputs)
    assert config.state_rate == rate
    assert config.control_period == get_scenario(scenario).cfg.control_period
