"""Record (or check) the golden episodes that guard a redesign: same inputs, same results.

The episodes run through the command line only (``m3p2i run`` and ``m3p2i up``),
whose names and options are kept stable, so the recorder works on the tree
before a change and after it:

- Table I, in-process: trials 0-2 of middle-corner and corner-corner with the
  ``multi`` and ``aip`` skills;
- Table II, in-process: vanilla 0-2, reactive 0-2, shelf 1, table 1;
- one lock-step ``m3p2i up`` episode per scenario.

The episodes are the same on every x86-64 host with AVX2 and FMA: the control path
takes no numpy function whose code depends on the CPU and no BLAS or LAPACK
(``core/numerics.py`` says how). :data:`SETTINGS` are the run-time settings that make
this host compute as another host would: numpy without its AVX-512 paths (what an
AVX2 host runs) and OpenBLAS on another kernel than the host's; the episodes must come
out the same under each.

Usage::

    python tests/golden/record.py                    # write tests/golden/episodes.json
    python tests/golden/record.py --check            # compare with it, print the differences
    python tests/golden/record.py --check --setting numpy-no-avx512

``tests/stack/test_golden.py`` (marked slow) runs the check.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "episodes.json"

#: Result fields compared exactly (timing fields such as the rate are left out).
FIELDS = (
    "success",
    "time",
    "pos_error",
    "pos_error_at_success",
    "ori_error",
    "collisions",
    "left_arena",
    "recoveries",
    "grasp",
    "grasp_tilt",
    "alternatives_seen",
)


#: Setting name -> the environment that makes numpy and OpenBLAS compute as on another
#: host. ``NPY_DISABLE_CPU_FEATURES`` may name features a host lacks (numpy ignores
#: those); ``OPENBLAS_CORETYPE=Prescott`` (SSE3) runs on every x86-64 host and is the
#: kernel no current host picks by itself.
SETTINGS: dict[str, dict[str, str]] = {
    "as-is": {},
    "numpy-no-avx512": {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"},
    "openblas-prescott": {"OPENBLAS_CORETYPE": "Prescott"},
}


def episodes() -> dict[str, list[str]]:
    """Episode name -> ``m3p2i`` arguments (without ``--json``)."""
    out: dict[str, list[str]] = {}
    for case in ("middle-corner", "corner-corner"):
        for skill in ("multi", "aip"):
            for seed in range(3):
                out[f"table1/{case}/{skill}/{seed}"] = [
                    "run", "push-pull", "--case", case, "--skill", skill, "--seed", str(seed),
                    "--timeout", "60", "--quiet",
                ]  # fmt: skip
    table2 = [("vanilla", s) for s in range(3)] + [("reactive", s) for s in range(3)]
    for case, seed in [*table2, ("shelf", 1), ("table", 1)]:
        out[f"table2/{case}/{seed}"] = [
            "run", "pick-place", "--case", case, "--seed", str(seed), "--timeout", "20", "--quiet",
        ]  # fmt: skip
    out["up/push-pull/corner-corner/0"] = [
        "up", "push-pull", "--case", "corner-corner", "--seed", "0", "--until-done", "--quiet",
    ]  # fmt: skip
    out["up/pick-place/vanilla/0"] = [
        "up", "pick-place", "--case", "vanilla", "--seed", "0", "--until-done", "--quiet",
    ]  # fmt: skip
    return out


def _plans(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Every plan change: its sim time and the (action, params) of each alternative."""
    return [
        {
            "time": p["time"],
            "alternatives": [
                {"action": a["action"], "params": a.get("params", {})} for a in p["alternatives"]
            ],
        }
        for p in doc.get("plans", [])
    ]


def _disturbances(doc: dict[str, Any]) -> list[dict[str, Any]]:
    return [
        {k: d[k] for k in ("name", "time", "cube", "to", "recovered") if k in d}
        for d in doc.get("disturbances", [])
    ]


def summary(doc: dict[str, Any]) -> dict[str, Any]:
    """The compared part of one episode's result JSON."""
    out = {k: doc[k] for k in FIELDS if k in doc}
    out["plans"] = _plans(doc)
    if "disturbances" in doc:
        out["disturbances"] = _disturbances(doc)
    return out


def run_one(argv: list[str], python: str, setting: str = "as-is") -> dict[str, Any]:
    """One episode's summary, run as ``python -m m3p2i_aip.cli.main ARGV`` under ``setting``."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "r.json"
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
        env.update(SETTINGS[setting])
        proc = subprocess.run(
            [python, "-m", "m3p2i_aip.cli.main", *argv, "--json", str(path)],
            env=env,
            capture_output=True,
            text=True,
            timeout=900,
        )
        if not path.exists():
            raise RuntimeError(
                f"{' '.join(argv)} wrote no result (rc {proc.returncode}):\n{proc.stderr[-2000:]}"
            )
        return summary(json.loads(path.read_text()))


def record(
    names: list[str] | None = None, python: str = sys.executable, setting: str = "as-is"
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, argv in episodes().items():
        if names and name not in names:
            continue
        out[name] = run_one(argv, python, setting)
        print(
            f"{name}: success={out[name].get('success')} time={out[name].get('time')}", flush=True
        )
    return out


def differences(golden: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """One line per episode field that differs (empty when identical)."""
    diffs: list[str] = []
    for name, want in golden.items():
        got = now.get(name)
        if got is None:
            continue
        # the fields the golden run had: a redesign may add fields
        diffs.extend(
            f"{name}: {key}: golden {want.get(key)!r} != now {got.get(key)!r}"
            for key in sorted(want)
            if want.get(key) != got.get(key)
        )
    return diffs


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="compare with the recorded file")
    p.add_argument("--only", action="append", default=[], help="episode name (repeatable)")
    p.add_argument("--out", type=Path, default=GOLDEN)
    p.add_argument("--setting", choices=sorted(SETTINGS), default="as-is")
    args = p.parse_args()
    now = record(args.only or None, setting=args.setting)
    if args.check:
        golden = json.loads(GOLDEN.read_text())
        diffs = differences(golden, now)
        print("\n".join(diffs) if diffs else f"identical: {len(now)} episodes")
        return 1 if diffs else 0
    args.out.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
    print(f"wrote {args.out} ({len(now)} episodes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
