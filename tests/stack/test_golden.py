"""The golden episodes (tests/golden/episodes.json) are the same now, on this host and as
other hosts compute them: in-process bit for bit, over the stack in lock-step.

What is pinned, and why: an MPPI episode turns a difference in the last bit of one cost
into another episode, and numpy and OpenBLAS choose their code by the CPU at run time
(numpy's float64 ``exp``, ``log``, ``arctan2``, ... take AVX-512 paths where the CPU has
them; OpenBLAS's kernels sum products in other orders), so the episodes recorded on one
host differed on another. The control path now computes with neither
(``core/numerics.py``: glibc's libm through numba, fixed-order sums, exact or MuJoCo
solves), so the episodes are the same on every x86-64 host with AVX2 and FMA. Each test
runs its episodes under every setting of ``record.SETTINGS``, which makes this host
compute as another would (numpy without AVX-512, OpenBLAS on another kernel): a
dependence on the host that comes back fails here on any host.

Two in-process ones under every setting in the default run; all 22 under every setting
(``python tests/golden/record.py --check --setting S``) as the slow test. A lock-step
stack on a heavily loaded host can differ when a plan misses its wait (the controller
then uses the plan before it).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parents[1] / "golden"
sys.path.insert(0, str(HERE))
import record  # noqa: E402


@pytest.mark.parametrize("setting", sorted(record.SETTINGS))
@pytest.mark.parametrize("name", ["table1/corner-corner/aip/1", "table2/reactive/0"])
def test_a_golden_episode_is_the_same(name: str, setting: str) -> None:
    golden = json.loads(record.GOLDEN.read_text())
    now = record.record([name], setting=setting)
    assert record.differences({name: golden[name]}, now) == []


@pytest.mark.slow
@pytest.mark.parametrize("setting", sorted(record.SETTINGS))
def test_every_golden_episode_is_the_same(setting: str) -> None:
    golden = json.loads(record.GOLDEN.read_text())
    assert record.differences(golden, record.record(setting=setting)) == []
