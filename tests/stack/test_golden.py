"""The golden episodes (tests/golden/episodes.json, recorded before the scenario redesign;
push-pull's recorded again with its pull room term) are the same now: in-process bit for
bit, over the stack in lock-step.

Two in-process ones in the default run; all 22 (``python tests/golden/record.py
--check``) as a slow test. A lock-step stack on a heavily loaded host can differ when a
plan misses its wait (the controller then uses the plan before it).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parents[1] / "golden"
sys.path.insert(0, str(HERE))
import record  # noqa: E402


@pytest.mark.parametrize("name", ["table1/corner-corner/aip/1", "table2/reactive/0"])
def test_a_golden_episode_is_the_same(name: str) -> None:
    golden = json.loads(record.GOLDEN.read_text())
    now = record.record([name])
    assert record.differences({name: golden[name]}, now) == []


@pytest.mark.slow
def test_every_golden_episode_is_the_same() -> None:
    golden = json.loads(record.GOLDEN.read_text())
    assert record.differences(golden, record.record()) == []
