"""``m3p2i bench realtime`` (bench/realtime.py): its cases, and one realtime run (slow)."""

from __future__ import annotations

import pytest
from m3p2i_aip.bench.realtime import parse_case, run_realtime
from m3p2i_aip.core.scenario import FieldError

from tests.support import scenario_bundle, watchdog

_watchdog = watchdog(300.0)


def test_a_case_takes_its_episode_options() -> None:
    pp = scenario_bundle("pick-place")
    assert parse_case(pp, "reactive:stick=true") == ("reactive", {"stick": True})
    assert parse_case(pp, "shelf") == ("shelf", {})
    with pytest.raises(FieldError, match="unknown case 'bogus'"):
        parse_case(pp, "bogus")
    with pytest.raises(FieldError, match="key=value"):
        parse_case(pp, "reactive:stick")
    with pytest.raises(FieldError, match="stik"):
        parse_case(pp, "reactive:stik=true")


@pytest.mark.slow
def test_one_realtime_run_against_the_same_in_process() -> None:
    doc = run_realtime(scenario_bundle("push-pull"), runs=1)
    (row,) = doc["rows"]
    assert row["successes"] == 1, row
    assert row["hz_p50"] > 0 and row["inprocess_hz_p50"] > 0
    # paced at the control period: the reference is the lesser of the two rates
    assert row["paced_hz"] == pytest.approx(25.0)
    assert row["reference_hz"] == min(row["paced_hz"], row["inprocess_hz_p50"])
    assert row["hz_p50"] <= row["paced_hz"] * 1.05, row  # never faster than the period
    assert row["hz_p50_ratio"] == pytest.approx(row["hz_p50"] / row["reference_hz"], abs=2e-3)
    assert row["latency_p50_ms"] is not None
    assert {"rollout", "iteration"} <= set(row["phases_ms"])
