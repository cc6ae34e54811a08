"""``m3p2i bench table1`` / ``table2`` / ``table <scenario>``: a scenario's results table.

The table is the scenario's data (``table_of``, the scenario's ``table``: cases, methods, columns,
the paper's numbers); Table I is push-pull's and Table II pick-place's.
Cases x methods x N seeded trials; trial i of a case uses seed ``first_seed +
i`` for the start (the same starts for every method) and for the controller,
so the methods compare on equal terms. Transport ``inprocess`` runs the
closed loop of ``services/loop.py``; ``zenoh`` runs the services as processes
over a router in lock-step (``bench/stack_runner.py``). Writes
``out/results.json`` (one row per case and method), ``out/trials.json`` and
``out/results.md`` beside the paper's figures.
"""

from __future__ import annotations

import json
import logging
import re
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import JsonValue

from ..core.m3p2i.rollout import RolloutBackend
from ..core.scenario import Scenario
from ..scenarios.addons import Column, TableSpec, table_of
from ..schemas.messages import ResetRequest
from ..services.loop import EpisodeResult, run_episode
from ..services.plan_sources import plan_source
from .progress import Progress
from .stack_runner import StackRunner

__all__ = ["TRANSPORTS", "run_table", "summarize", "to_markdown"]

log = logging.getLogger("m3p2i.bench.table")

TRANSPORTS = ("zenoh", "inprocess")


def column_key(col: Column) -> str:
    """The results.json key of a sum or count column (its label, as a name)."""
    return re.sub(r"[^a-z0-9]+", "_", col.label.lower()).strip("_")


def _number(value: object) -> float:
    if isinstance(value, list | tuple):
        return float(len(value))
    return float(value) if value is not None else float("nan")  # type: ignore[arg-type]


def summarize(
    table: TableSpec, case: str, method: str, results: Sequence[EpisodeResult]
) -> dict[str, Any]:
    """One row of results.json: the columns of ``table`` over the trials."""
    ok = [r for r in results if r.success]
    row: dict[str, Any] = {
        "case": case,
        "method": method,
        "trials": len(results),
        "success_rate": len(ok) / max(len(results), 1),
    }
    for col in table.columns:
        pool = ok if col.agg in ("mean_std_ok", "count_ok") else list(results)
        values = [r.value(col.field) for r in pool]
        if col.agg in ("mean_std", "mean_std_ok"):
            arr = np.array([_number(v) for v in values])
            row[f"{col.field}_mean"] = float(arr.mean()) if len(arr) else None
            row[f"{col.field}_std"] = float(arr.std()) if len(arr) else None
        elif col.agg == "sum":
            row[column_key(col)] = float(sum(_number(v) for v in values))
        else:
            row[column_key(col)] = sum(1 for v in values if v == col.value)
    row["controller_hz_median"] = float(np.median([r.controller_hz_median for r in results]))
    return row


def _fmt(mean: float | None, std: float | None) -> str:
    if mean is None or std is None:
        return "-"
    return f"{mean:.4f} ({std:.4f})"


def _cell(col: Column, row: Mapping[str, Any]) -> str:
    if col.agg in ("mean_std", "mean_std_ok"):
        return _fmt(row.get(f"{col.field}_mean"), row.get(f"{col.field}_std"))
    value = row[column_key(col)]
    return f"{value:g}" if isinstance(value, float) else str(value)


def to_markdown(table: TableSpec, rows: Sequence[Mapping[str, Any]], header: str) -> str:
    """results.md: the rows beside the paper's entries (where the paper has them)."""
    paper_cols: list[str] = []
    for entries in table.paper.values():
        paper_cols.extend(c for c in entries if c not in paper_cols)
    cols = ["case", "method", "success", *(c.label for c in table.columns), "Hz"]
    cols += [f"paper {c}" for c in paper_cols]
    lines = [f"# {table.title}", "", header, *table.notes, "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]  # fmt: skip
    for r in rows:
        method = table.paper_method.get(r["method"], r["method"])
        paper = table.paper.get((r["case"], method), {})
        cells = [r["case"], r["method"], f"{100 * r['success_rate']:.0f} %"]
        cells += [_cell(c, r) for c in table.columns]
        cells.append(f"{r['controller_hz_median']:.1f}")
        cells += [paper.get(c, "") for c in paper_cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_table(
    scenario: Scenario,
    trials: int,
    out: Path,
    *,
    cases: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    timeout: float | None = None,
    nthread: int | None = None,
    transport: str = "inprocess",
    first_seed: int = 0,
    options: Mapping[str, JsonValue] | None = None,
) -> list[dict[str, Any]]:
    """Run the scenario's table; write ``out/results.json``, ``trials.json``, ``results.md``.

    ``options``: episode options of every trial (pick-place's ``stick``);
    trials use seeds ``first_seed .. first_seed + trials - 1`` (to shard a long
    table across machines or re-run a range).
    """
    table = table_of(scenario)
    cases = tuple(cases or table.default_cases)
    methods = tuple(methods or table.default_methods)
    if transport not in TRANSPORTS:
        raise ValueError(f"transport: unknown {transport!r}; known: {', '.join(TRANSPORTS)}")
    for c in cases:
        if c not in scenario.cases:
            raise ValueError(
                f"unknown {scenario.name} case {c!r}; known: {', '.join(scenario.cases)}"
            )
    limit = scenario.default_timeout if timeout is None else timeout
    opts = dict(options or {})
    rows: list[dict[str, Any]] = []
    trials_log: list[dict[str, Any]] = []
    out.mkdir(parents=True, exist_ok=True)
    runner: StackRunner | None = None
    backend: RolloutBackend | None = None
    if transport == "zenoh":
        runner = StackRunner(scenario, limit)
    else:
        backend = RolloutBackend.for_controller(
            scenario.rollout_model, scenario.cfg.controller, 2, nthread
        )
    progress = Progress(len(cases) * len(methods) * trials, f"{scenario.name} table")
    try:
        for case in cases:
            for method in methods:
                results: list[EpisodeResult] = []
                for seed in range(first_seed, first_seed + trials):
                    t0 = time.perf_counter()
                    if runner is not None:
                        r = runner.run(case, method, seed, opts)
                    else:
                        assert backend is not None
                        request = ResetRequest(
                            scenario=scenario.name, case=case, seed=seed, options=opts
                        )
                        r = run_episode(
                            scenario, request, plan_source(scenario, method), seed=seed,
                            timeout=limit, backend=backend,
                        )  # fmt: skip
                    results.append(r)
                    trials_log.append({"case": case, "method": method, "seed": seed,
                                       **r.to_json()})  # fmt: skip
                    progress.step(
                        f"{case} {method} seed {seed}: {'ok' if r.success else 'FAIL'} "
                        f"t={r.time:.2f}s wall={time.perf_counter() - t0:.1f}s"
                    )
                rows.append(summarize(table, case, method, results))
                (out / "results.json").write_text(json.dumps({"rows": rows}, indent=2))
    finally:
        progress.close()
        if runner is not None:
            runner.close()
        if backend is not None:
            backend.close()
    header = (
        f"Ours: MuJoCo, transport = {transport}, {trials} trials per cell, "
        f"observer {json.dumps(scenario.cfg.observer.model_dump())}"
        + (f", options {json.dumps(opts)}" if opts else "")
        + "."
    )
    (out / "results.json").write_text(
        json.dumps(
            {"scenario": scenario.name, "transport": transport, "options": opts,
             "observer": scenario.cfg.observer.model_dump(), "rows": rows},
            indent=2,
        )
    )  # fmt: skip
    (out / "trials.json").write_text(json.dumps(trials_log, indent=1))
    (out / "results.md").write_text(to_markdown(table, rows, header))
    return rows
