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


def test_table2_smoke(tmp_path, capsys):
    from m3p2i_aip.bench.table2 import run_table2

    rows = run_table2(1, tmp_path, ("vanilla",), timeout=12.0, first_seed=1)
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["rows"] == rows and len(rows) == 1
    row = rows[0]
    assert set(row) >= {
        "task", "trials", "success_rate", "pos_error_mean", "pos_error_std",
        "time_mean", "time_std", "recoveries",
    }  # fmt: skip
    assert row["task"] == "vanilla" and row["trials"] == 1
    assert row["success_rate"] == 1.0  # seed 1 stacks the cube in 3.2 s sim
    assert row["pos_error_mean"] < 0.01
    assert "| vanilla | 1 |" in (tmp_path / "results.md").read_text()
    assert "vanilla  trial  1: ok" in capsys.readouterr().out
    trials = json.loads((tmp_path / "trials.json").read_text())
    assert trials[0]["seed"] == 1 and trials[0]["grasp"] == "top"


def test_speed_pick_place_smoke():
    from m3p2i_aip.bench.speed_pick_place import run_speed_pick_place

    doc = run_speed_pick_place(iterations=3)
    assert doc["scenario"] == "pick-place" and doc["alternatives"] == 2
    for state in ("free", "holding", "carry"):
        row = doc[state]
        assert row["iteration_ms_median"] > 0 and row["limit_ms"] > 0
        assert row["ratio_to_limit"] > 0.5
    assert doc["carry"]["alternatives"] == 2  # prePlace and its fine copy
