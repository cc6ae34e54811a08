"""Small smoke runs of each benchmark (the full runs are `m3p2i bench ...`)."""

import json

import pytest
from m3p2i_aip.bench.speed import run_speed
from m3p2i_aip.bench.table1 import run_table1


def test_speed_smoke():
    doc = run_speed(iterations=3)
    assert (
        doc["alternatives"] == 2 and doc["samples_per_alternative"] == 200 and doc["horizon"] == 15
    )
    for state in ("free", "contact"):
        row = doc[state]
        assert {"iteration_ms_median", "limit_ms", "ratio_to_limit", "hz"} <= set(row)
        assert row["iteration_ms_median"] > 0 and row["limit_ms"] > 0
        assert row["ratio_to_limit"] > 0.5  # a controller cannot beat its own rollouts by 2x


@pytest.mark.parametrize("transport", ["inprocess", "zenoh"])
def test_table1_smoke(tmp_path, transport):
    rows = run_table1(
        1,
        0.15,
        tmp_path,
        cases=("middle-corner",),
        skills=("multi",),
        timeout=20.0,
        transport=transport,
    )
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["rows"] == rows and len(rows) == 1
    row = rows[0]
    assert set(row) >= {
        "case",
        "skill",
        "trials",
        "success_rate",
        "pos_error_mean",
        "pos_error_std",
        "ori_error_mean",
        "ori_error_std",
        "time_mean",
        "time_std",
        "timeouts",
        "collisions",
    }
    assert row["success_rate"] == 1.0
    assert "| middle-corner | multi |" in (tmp_path / "results.md").read_text()
    assert doc["transport"] == transport
