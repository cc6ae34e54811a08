"""``m3p2i run push-pull``: one closed-loop episode in simulated time."""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from ..scenarios.push_pull.cases import CASES, StartError, make_start, validate_start
from ..scenarios.push_pull.scenario import PushPullConfig, PushPullScenario
from ..scenarios.push_pull.world import PushPullWorld, Start
from ..services.loop import EpisodeResult, run_push_pull
from ..services.plan_sources import SKILLS, AipSource, FixedSkills
from .errors import UsageError
from .output import write_json

log = logging.getLogger("m3p2i.run")


def parse_xy(field: str, text: str | None) -> tuple[float, float] | None:
    """'X,Y' -> (x, y) in metres; raises UsageError naming ``field``."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise UsageError(field, f"expected X,Y in metres, got {text!r}") from None
    if not (np.isfinite(x) and np.isfinite(y)):
        raise UsageError(field, f"expected finite numbers, got {text!r}")
    return (x, y)


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario name: push-pull | pick-place")
    p.add_argument(
        "--case",
        default=None,
        help=f"push-pull: {'|'.join(CASES)} (middle-corner); "
        "pick-place: vanilla|reactive|shelf|table (vanilla)",
    )
    p.add_argument("--skill", default="aip", help="|".join(SKILLS))
    p.add_argument("--robot", help="robot start X,Y (m)")
    p.add_argument("--box", help="box start X,Y (m)")
    p.add_argument("--goal", help="goal X,Y (m)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=None, help="sim seconds (60; pick-place 20)")
    p.add_argument("--delta", type=float, default=None, help="goal threshold (m), default 0.15")
    p.add_argument("--threads", type=int, default=None, help="rollout threads (default: all cores)")
    p.add_argument("--no-obstacle", action="store_true", help="keep the dynamic obstacle still")
    p.add_argument(
        "--stick", action="store_true", help="pick-place: move the stick across the table once"
    )
    p.add_argument("--json", type=Path, help="write the result as JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def build_config(delta: float | None) -> PushPullConfig:
    """The default config with CLI overrides; invalid values raise UsageError."""
    base = PushPullConfig()
    if delta is None:
        return base
    try:
        obs = base.observer.model_copy(update={"delta": delta})
        return PushPullConfig.model_validate({**base.model_dump(), "observer": obs.model_dump()})
    except ValidationError as err:
        first = err.errors()[0]
        raise UsageError("delta", first["msg"]) from None


def start_from_args(cfg: PushPullConfig, args: argparse.Namespace) -> Start:
    """The seeded case start with --robot/--box/--goal overrides, validated."""
    if args.case not in CASES:
        raise UsageError("case", f"unknown case {args.case!r}; known: {', '.join(CASES)}")
    try:
        start = make_start(cfg.arena, args.case, args.seed)
        over: dict[str, Any] = {}
        for name in ("robot", "box", "goal"):
            xy = parse_xy(f"--{name}", getattr(args, name))
            if xy is not None:
                over[name] = xy
        if getattr(args, "no_obstacle", False):
            over["dyn_speed"] = 0.0
        start = replace(start, **over)
        validate_start(cfg.arena, start)
    except StartError as err:
        raise UsageError(
            f"--{err.field}" if err.field != "case" else "case", str(err).split(": ", 1)[1]
        ) from None
    return start


def make_plan_source(
    skill: str, scenario: PushPullScenario, start: Start
) -> FixedSkills | AipSource:
    if skill not in SKILLS:
        raise UsageError("skill", f"unknown skill {skill!r}; known: {', '.join(SKILLS)}")
    if skill == "aip":
        return AipSource(start.goal)
    return FixedSkills(scenario.specs_for(skill, np.asarray(start.goal)))


def episode(args: argparse.Namespace, progress: bool) -> EpisodeResult:
    if args.scenario != "push-pull":
        raise UsageError(
            "scenario", f"unknown scenario {args.scenario!r}; known: pick-place, push-pull"
        )
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError("timeout", "must be > 0 seconds")
    if args.threads is not None and args.threads < 1:
        raise UsageError("threads", "must be >= 1")
    cfg = build_config(args.delta)
    scenario = PushPullScenario(cfg)
    start = start_from_args(cfg, args)
    source = make_plan_source(args.skill, scenario, start)
    next_print = [0.0]

    def show(t: float, world: PushPullWorld, shares: dict[str, float]) -> None:
        if t + 1e-9 < next_print[0]:
            return
        next_print[0] += 1.0
        sh = " ".join(f"{k.split('(')[0]}={v:.2f}" for k, v in shares.items())
        b = world.box_pos()
        print(
            f"t={t:5.2f}s box=({b[0]:+.2f},{b[1]:+.2f}) "
            f"dist={world.errors().pos:.3f} m share[{sh}]",
            flush=True,
        )

    result = run_push_pull(
        scenario,
        start,
        source,
        seed=args.seed,
        timeout=args.timeout,
        nthread=args.threads,
        progress=show if progress else None,
    )
    result.config = {
        "case": args.case,
        "skill": args.skill,
        "seed": args.seed,
        "delta": cfg.observer.delta,
        "ori_threshold": cfg.observer.ori_threshold,
        "timeout": args.timeout,
        "start": {
            "robot": list(start.robot),
            "box": list(start.box),
            "goal": list(start.goal),
            "dyn_pos": list(start.dyn_pos),
            "dyn_heading": start.dyn_heading,
            "dyn_speed": start.dyn_speed,
        },
        "controller": cfg.controller.model_dump(),
        "weights": cfg.weights.model_dump(),
    }
    return result


def cmd_run(args: argparse.Namespace) -> int:
    if args.scenario == "pick-place":
        from .run_pick_place import cmd_run_pick_place

        args.case = args.case or "vanilla"
        args.timeout = 20.0 if args.timeout is None else args.timeout
        return cmd_run_pick_place(args)
    args.case = args.case or "middle-corner"
    args.timeout = 60.0 if args.timeout is None else args.timeout
    result = episode(args, progress=not args.quiet)
    status = "SUCCESS" if result.success else "FAIL"
    print(
        f"result: {status} scenario={result.scenario} time={result.time:.2f}s "
        f"pos_error={result.pos_error:.4f}m ori_error={result.ori_error:.4f} "
        f"collisions={result.collisions} controller_hz_median={result.controller_hz_median:.1f}",
        flush=True,
    )
    write_json(args.json, result.to_json())
    return 0 if result.success else 1
