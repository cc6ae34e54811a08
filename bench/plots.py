"""Figures (matplotlib, PNG): a results table beside the paper's, and one episode.

:func:`table_figure` draws each mean (std) column of a scenario's table (Table I:
position error, orientation error, time; Table II: position error, time) as
bars per case and method, ours with the std as an error bar and every trial as
a dot, the paper's entry for the same cell hatched beside it (an entry the
paper reports as "time-out" is written instead of drawn). :func:`episode_figure`
draws one episode: each alternative's weight share over time (stacked, they sum
to 1) with the plan changes marked, and beside it the paths of the scenario's
tracks on the arena or the workspace, coloured by the alternative holding the
largest share at that moment, over the static scene.

Figures are built on :class:`matplotlib.figure.Figure` (no pyplot state), so
they can be drawn from any thread.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from ..scenarios.addons import Column, TableSpec
from ..services.render.episode import EpisodeLog

__all__ = [
    "episode_figure",
    "paper_value",
    "plots_from_results",
    "table_figure",
    "table_figures",
]

_AXES = "xyz"
_MEAN_STD = re.compile(r"^\s*([-+0-9.eE]+)\s*(?:\(\s*([-+0-9.eE]+)\s*\))?\s*$")


def paper_value(text: str) -> tuple[float, float] | None:
    """``"0.1061 (0.0212)"`` -> (0.1061, 0.0212); None for anything else (``time-out``)."""
    m = _MEAN_STD.match(text)
    if m is None:
        return None
    return float(m.group(1)), float(m.group(2)) if m.group(2) else 0.0


def _rgb(c: Sequence[int]) -> tuple[float, float, float]:
    return (c[0] / 255, c[1] / 255, c[2] / 255)


def _metric_columns(table: TableSpec) -> list[Column]:
    return [c for c in table.columns if c.agg in ("mean_std", "mean_std_ok")]


def _paper_entries(table: TableSpec, col: Column, case: str, method: str) -> list[tuple[str, str]]:
    """(label, text) of the paper's entries for ``col`` in the cell of ``case`` / ``method``."""
    entries = table.paper.get((case, table.paper_method.get(method, method)), {})
    out: list[tuple[str, str]] = []
    for key, text in entries.items():
        if key == col.label:
            out.append(("paper", text))
        elif table.paper_columns.get(key) == col.label:
            out.append((f"paper {key}", text))
    return out


def _trial_values(
    trials: Sequence[Mapping[str, Any]], col: Column, case: str, method: str
) -> list[float]:
    vals: list[float] = []
    for t in trials:
        if t.get("case") != case or t.get("method") != method:
            continue
        if col.agg == "mean_std_ok" and not t.get("success"):
            continue
        v = t.get(col.field)
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            vals.append(float(v))
    return vals


def _metric_axes(
    ax: Axes,
    table: TableSpec,
    col: Column,
    rows: Sequence[Mapping[str, Any]],
    trials: Sequence[Mapping[str, Any]],
) -> None:
    cases = list(dict.fromkeys(r["case"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    by_cell = {(r["case"], r["method"]): r for r in rows}
    # every bar of a case group: (method, source label, mean, std, text)
    groups: list[list[tuple[str, str, float | None, float, str]]] = []
    for case in cases:
        bars: list[tuple[str, str, float | None, float, str]] = []
        for method in methods:
            row = by_cell.get((case, method))
            if row is None:
                continue
            mean = row.get(f"{col.field}_mean")
            std = row.get(f"{col.field}_std") or 0.0
            bars.append((method, "ours", mean, float(std), ""))
            for label, text in _paper_entries(table, col, case, method):
                pv = paper_value(text)
                bars.append((method, label, pv[0] if pv else None, pv[1] if pv else 0.0, text))
        groups.append(bars)
    palette = [f"C{i}" for i in range(10)]
    colour = {m: palette[i % 10] for i, m in enumerate(methods)}
    sources = list(dict.fromkeys(b[1] for g in groups for b in g))
    hatch = {s: ("" if s == "ours" else ["//", "\\\\", "xx", ".."][i % 4])
             for i, s in enumerate(sources)}  # fmt: skip
    width = 0.8 / max(1, max((len(g) for g in groups), default=1))
    top = 0.0
    means: list[float] = []
    for gi, bars in enumerate(groups):
        for bi, (method, source, mean, std, text) in enumerate(bars):
            x = gi - 0.4 + width * (bi + 0.5)
            if mean is None or not math.isfinite(mean):
                label = text or ("no success" if col.agg == "mean_std_ok" else "none")
                ax.text(x, 0, label, rotation=90, ha="center", va="bottom", fontsize=7)
                continue
            means.append(mean)
            ax.bar(
                x, mean, width * 0.92, yerr=std if std else None, capsize=2,
                color=colour[method], alpha=1.0 if source == "ours" else 0.45,
                hatch=hatch[source], edgecolor="black", linewidth=0.5,
            )  # fmt: skip
            top = max(top, mean + std)
            if source == "ours":
                vals = _trial_values(trials, col, cases[gi], method)
                if vals:
                    jitter = np.linspace(-0.25, 0.25, len(vals)) * width if len(vals) > 1 else [0]
                    ax.scatter(x + np.asarray(jitter), vals, s=6, color="black", zorder=3,
                               alpha=0.6, linewidths=0)  # fmt: skip
                    top = max(top, max(vals))
    ax.set_xticks(range(len(cases)), cases)
    ax.set_title(col.label)
    positive = [m for m in means if m > 0]
    if positive and max(positive) / min(positive) > 100:  # e.g. push's 7 m beside 0.1 m
        ax.set_yscale("log")
        ax.set_title(f"{col.label} (log scale)")
    else:
        ax.set_ylim(0, top * 1.15 if top > 0 else 1)
    ax.grid(axis="y", alpha=0.3)
    handles: list[Any] = [Patch(color=colour[m], label=m) for m in methods]
    handles += [Patch(facecolor="white", edgecolor="black", hatch=hatch[s], label=s)
                for s in sources if s != "ours"]  # fmt: skip
    ax.legend(handles=handles, fontsize=7, loc="upper left")


def table_figure(
    table: TableSpec,
    rows: Sequence[Mapping[str, Any]],
    trials: Sequence[Mapping[str, Any]],
    path: Path,
    subtitle: str = "",
) -> Path:
    """Every mean (std) column of ``table`` for ``rows`` (results.json) and ``trials``
    (trials.json) beside the paper's, one panel each, into ``path`` (PNG)."""
    cols = _metric_columns(table)
    if not cols:
        raise ValueError(f"{table.title} has no mean (std) column to draw")
    fig = Figure(figsize=(4.2 * len(cols), 3.8), layout="constrained")
    for ax, col in zip(fig.subplots(1, len(cols), squeeze=False)[0], cols, strict=True):
        _metric_axes(ax, table, col, rows, trials)
    fig.suptitle(table.title + (f"\n{subtitle}" if subtitle else ""), fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def table_figures(
    table: TableSpec,
    rows: Sequence[Mapping[str, Any]],
    trials: Sequence[Mapping[str, Any]],
    out: Path,
    name: str,
    subtitle: str = "",
) -> list[Path]:
    """``out/<name>.png`` (every column) and ``out/<name>_<column>.png`` (one each)."""
    paths = [table_figure(table, rows, trials, out / f"{name}.png", subtitle)]
    for col in _metric_columns(table):
        one = TableSpec(**{**table.__dict__, "columns": (col,)})
        slug = re.sub(r"[^a-z0-9]+", "_", col.label.lower()).strip("_")
        paths.append(table_figure(one, rows, trials, out / f"{name}_{slug}.png", subtitle))
    return paths


def plots_from_results(table: TableSpec, results: Path, out: Path, name: str) -> list[Path]:
    """The figures of a table run (``results/results.json`` and ``trials.json`` written by
    ``bench table``) into ``out`` (:func:`table_figures`)."""
    doc = json.loads((results / "results.json").read_text())
    trials_file = results / "trials.json"
    trials = json.loads(trials_file.read_text()) if trials_file.exists() else []
    rows = doc["rows"] if isinstance(doc, dict) else doc
    n = max((int(r.get("trials", 0)) for r in rows), default=0)
    subtitle = f"ours: MuJoCo, {doc.get('transport', '?')}, {n} trials per cell; paper: IsaacGym"
    return table_figures(table, rows, trials, out, name, subtitle)


def _shares_axes(ax: Axes, log: EpisodeLog) -> None:
    t = np.asarray(log.times)
    keys = list(log.colours)
    if len(t) == 0 or not keys:
        ax.text(0.5, 0.5, "no controller step", ha="center", transform=ax.transAxes)
        return
    ys = np.array([[s.get(k, 0.0) for s in log.shares] for k in keys])
    colours = [_rgb(log.colours[k]) for k in keys]
    ax.stackplot(t, ys, colors=colours, labels=[log.labels.get(k, k) for k in keys],
                 alpha=0.85, step="post")  # fmt: skip
    span = float(t[-1] - t[0]) or 1.0
    level, last = 0, -math.inf
    for i, (time, plan) in enumerate(log.plans):
        if i:
            ax.axvline(time, color="black", linestyle="--", linewidth=0.8)
        level = level + 1 if time - last < 0.08 * span else 0
        last = time
        names = ", ".join(dict.fromkeys(log.labels.get(k, k) for k in plan))
        ax.text(time, 1.01 + 0.07 * (level % 3), f" {names}", fontsize=7, va="bottom",
                ha="left", transform=ax.get_xaxis_transform())  # fmt: skip
    ax.set_xlim(float(t[0]), float(t[-1]) if len(t) > 1 else float(t[0]) + 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel("weight share")
    ax.legend(loc="lower left", fontsize=7, framealpha=0.8)


def _trajectory_axes(ax: Axes, log: EpisodeLog) -> None:
    a, b = log.plane
    for fp in log.footprints:
        face = fp.rgba[:3]
        if fp.radius > 0:
            patch: Any = Circle(tuple(fp.points), fp.radius)
        elif len(fp.points) >= 3:
            patch = Polygon(fp.points, closed=True)
        else:
            continue
        if fp.role == "static":
            patch.set(facecolor=face, alpha=min(0.9, 0.35 + 0.5 * fp.rgba[3]), edgecolor="none")
        elif fp.role == "start":
            patch.set(facecolor="none", edgecolor=face, linestyle=":", linewidth=1.2)
        else:
            patch.set(facecolor=face, alpha=0.6, edgecolor="black", linewidth=0.6)
        ax.add_patch(patch)
    keys = list(log.colours)
    lead = [max(keys, key=lambda k: s.get(k, -1.0)) if keys else "" for s in log.shares]
    styles: list[Literal["-", "--", ":", "-."]] = ["-", "--", ":", "-."]
    pts_all: list[np.ndarray] = []
    handles: list[Any] = []
    for i, name in enumerate(log.tracks):
        p = log.track_array(name)
        if len(p) == 0:
            continue
        xy = p[:, [a, b]]
        pts_all.append(xy)
        segs = np.stack([xy[:-1], xy[1:]], axis=1)
        n = len(segs)
        colours = [_rgb(log.colours[lead[j]]) if j < len(lead) and lead[j] else (0, 0, 0)
                   for j in range(n)]  # fmt: skip
        style = styles[i % len(styles)]
        lines = LineCollection(list(segs), colors=colours, linewidths=2.0 if i == 0 else 1.4,
                               linestyles=style)  # fmt: skip
        ax.add_collection(lines)
        ax.plot(*xy[0], marker="o", color="black", markersize=4)
        ax.plot(*xy[-1], marker="x", color="black", markersize=6)
        handles.append(Line2D([], [], color="black", linestyle=style, label=name))
    handles.append(Line2D([], [], color="black", marker="o", linestyle="", label="start"))
    handles.append(Line2D([], [], color="black", marker="x", linestyle="", label="end"))
    ax.legend(handles=handles, fontsize=7, loc="best", framealpha=0.8)
    if log.window is not None:
        ax.set_xlim(*log.window[0])
        ax.set_ylim(*log.window[1])
    elif pts_all:
        allp = np.concatenate(pts_all)
        shapes = [fp.points.reshape(-1, 2) for fp in log.footprints if fp.radius == 0]
        if shapes:
            allp = np.concatenate([allp, *shapes])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        pad = 0.05 * float(max(hi - lo)) + 1e-3
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{_AXES[a]} (m)")
    ax.set_ylabel(f"{_AXES[b]} (m)")


def episode_figure(log: EpisodeLog, path: Path) -> Path:
    """One episode (see the module docstring) into ``path`` (PNG)."""
    fig = Figure(figsize=(11, 4.6), layout="constrained")
    left, right = fig.subplots(1, 2, width_ratios=[1.35, 1])
    _shares_axes(left, log)
    _trajectory_axes(right, log)
    right.set_title("path, coloured by the alternative with the largest share", fontsize=9)
    title = log.title + (f" ({log.end})" if log.end else "")
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
