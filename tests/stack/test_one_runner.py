"""One episode run both ways, in process (``m3p2i run``) and over a lock-step stack
(``m3p2i up``), gives the same result document field by field: the two runners record
through one mechanism (services/episode_record.py), so they cannot drift.

Left out are the fields that say how it ran, not what happened: ``config`` (transport,
wall time, ...), the measured rates, and each runner's own figures (in process
``iteration_ms_median``, over the stack ``restarts``). Push-pull, because its episode
ends where it is observed done in both; pick-place's in-process result is read after
the gripper settles (``Scenario.settle``), which the stack's follower cannot do.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from m3p2i_aip.bench.netutil import free_loopback_endpoint

ROOT = Path(__file__).resolve().parents[2]
HOW = {"config", "controller_hz_median"}
OWN = {"run": {"iteration_ms_median"}, "up": {"restarts"}}


def _result(tmp_path: Path, *argv: str) -> dict:
    out = tmp_path / f"{argv[0]}.json"
    proc = subprocess.run(
        [sys.executable, "-m", "m3p2i_aip.cli.main", *argv, "--quiet", "--json", str(out)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    # an orderly stop is quiet: the bridge stops first and reports no controller lost
    assert "WARNING" not in proc.stderr, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    for key in OWN[argv[0]]:
        assert key in doc, f"{argv[0]}: no {key}"
        del doc[key]
    return {k: v for k, v in doc.items() if k not in HOW}


def test_an_episode_in_process_and_over_the_stack_records_the_same(tmp_path: Path) -> None:
    episode = ("push-pull", "--case", "corner-corner", "--seed", "0")
    inprocess = _result(tmp_path, "run", *episode, "--skill", "aip")
    stack = _result(tmp_path, "up", *episode, "--until-done", "--listen", free_loopback_endpoint())
    assert inprocess["success"] and inprocess["plans"], inprocess
    assert sorted(inprocess) == sorted(stack)
    for key in sorted(inprocess):
        assert inprocess[key] == stack[key], (
            f"{key}: in process {inprocess[key]!r}, stack {stack[key]!r}"
        )
