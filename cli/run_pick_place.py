"""``m3p2i run pick-place``: one closed-loop pick-and-place episode in simulated time.

Wire it into ``cli.main`` with ``add_args(parser)`` on the parser of the
``pick-place`` scenario and ``cmd_run_pick_place(args)`` as its handler.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from ..scenarios.pick_place.scenario import CASES, PickPlaceScenario, PickPlaceWorld
from ..services.loop_pick_place import PickPlaceResult, run_pick_place
from ..services.plan_sources_pick_place import PickPlaceAipSource
from .errors import UsageError
from .output import write_json

log = logging.getLogger("m3p2i.run.pick_place")


def add_args(p: argparse.ArgumentParser) -> None:
    """Options of ``m3p2i run pick-place``."""
    p.add_argument("--case", default="vanilla", help="|".join(CASES))
    p.add_argument("--seed", type=int, default=0, help="start jitter and disturbance seed")
    p.add_argument("--timeout", type=float, default=20.0, help="sim seconds")
    p.add_argument("--threads", type=int, default=None, help="rollout threads (default: all cores)")
    p.add_argument("--stick", action="store_true", help="move the stick across the table once")
    p.add_argument("--json", type=Path, help="write the result as JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def check_args(args: argparse.Namespace) -> None:
    """Raise UsageError(field, message) for bad input."""
    if args.case not in CASES:
        raise UsageError("case", f"unknown case {args.case!r}; known: {', '.join(CASES)}")
    if not (args.timeout is not None and np.isfinite(args.timeout) and args.timeout > 0):
        raise UsageError("timeout", "must be > 0 seconds")
    if args.seed is None or args.seed < 0:
        raise UsageError("seed", "must be >= 0")
    threads = getattr(args, "threads", None)
    if threads is not None and threads < 1:
        raise UsageError("threads", "must be >= 1")


def episode(args: argparse.Namespace, progress: bool) -> PickPlaceResult:
    """Run the episode the arguments describe."""
    check_args(args)
    scenario = PickPlaceScenario()
    start = scenario.start(args.case, args.seed, stick_moving=bool(getattr(args, "stick", False)))
    next_print = [0.0]

    def show(
        t: float, world: PickPlaceWorld, obs: dict[str, int], shares: dict[str, float]
    ) -> None:
        if t + 1e-9 < next_print[0]:
            return
        next_print[0] += 0.5
        sh = " ".join(f"{k}={v:.2f}" for k, v in shares.items())
        o = "".join(f"{k}={v} " for k, v in obs.items())
        print(f"t={t:5.2f}s {o}place_err={world.place_error():.3f} m share[{sh}]", flush=True)

    result = run_pick_place(
        scenario,
        start,
        PickPlaceAipSource(),
        seed=args.seed,
        timeout=args.timeout,
        nthread=getattr(args, "threads", None),
        progress=show if progress else None,
    )
    cfg = scenario.cfg
    result.config = {
        "case": args.case,
        "seed": args.seed,
        "timeout": args.timeout,
        "stick_moving": start.stick_moving,
        "start": {
            "cube_a": [round(float(x), 5) for x in start.cube_a],
            "cube_b": [round(float(x), 5) for x in start.cube_b],
        },
        "controller": cfg.controller.model_dump(),
        "control_period": cfg.control_period,
        "weights": cfg.weights.model_dump(),
        "observer": cfg.observer.model_dump(),
        "gripper": cfg.gripper.model_dump(),
    }
    return result


def cmd_run_pick_place(args: argparse.Namespace) -> int:
    """``m3p2i run pick-place``: 0 on success, 1 on failure (timeout)."""
    result = episode(args, progress=not getattr(args, "quiet", False))
    status = "SUCCESS" if result.success else "FAIL"
    print(
        f"result: {status} scenario={result.scenario} case={result.case} "
        f"time={result.time:.2f}s pos_error={result.pos_error:.4f}m grasp={result.grasp} "
        f"collisions={result.collisions} recoveries={result.recoveries} "
        f"controller_hz_median={result.controller_hz_median:.1f}",
        flush=True,
    )
    write_json(args.json, result.to_json())
    return 0 if result.success else 1
