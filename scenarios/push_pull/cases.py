"""Benchmark cases and start validation for push-pull (paper Table I).

middle-corner: robot (0, 0) and box (0, 2), each jittered by up to 0.2 m, goal
in one of the four corners. corner-corner: box in one corner, goal in another,
robot within 0.5 m of (0, 0). In both, the dynamic obstacle starts at a
random free place and heading, at 0.2 m/s. Everything is drawn from the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core.numerics import norm
from ...core.scenario import FieldError
from .config import ArenaConfig

CASES = ("middle-corner", "corner-corner")


@dataclass(frozen=True)
class Start:
    """Start of an episode: positions (x, y) in metres, yaw and heading in radians,
    the obstacle's speed in m/s (0 keeps it still)."""

    robot: tuple[float, float] = (0.0, 0.0)
    box: tuple[float, float] = (0.0, 2.0)
    goal: tuple[float, float] = (-3.75, -3.75)
    box_yaw: float = 0.0
    dyn_pos: tuple[float, float] = (0.0, -2.0)
    dyn_heading: float = 0.0
    dyn_speed: float = 0.2


def corners(cfg: ArenaConfig) -> list[tuple[float, float]]:
    """The four corner goals: a box there touches two walls."""
    c = cfg.wall_inner - cfg.box_half
    return [(-c, -c), (-c, c), (c, -c), (c, c)]


class StartError(FieldError):
    """An impossible start; ``field`` names the offending part (robot, box, goal, case)."""


def circle_box_gap(center: np.ndarray, box_c: np.ndarray, half: np.ndarray) -> float:
    """Distance from a point to an axis-aligned box's surface (negative inside)."""
    d = np.abs(center - box_c) - half
    outside = float(norm(np.maximum(d, 0.0)))
    inside = float(min(max(d[0], d[1]), 0.0))
    return outside + inside


def validate_start(cfg: ArenaConfig, start: Start) -> None:
    """Raise StartError naming the field when a start is impossible."""
    r = cfg.robot_radius
    bh = cfg.box_half
    lim_r = cfg.wall_inner - r + 1e-9
    lim_b = cfg.wall_inner - bh + 1e-9
    for name, pos, lim in (
        ("robot", start.robot, lim_r),
        ("box", start.box, lim_b),
        ("goal", start.goal, lim_b),
    ):
        p = np.asarray(pos, dtype=np.float64)
        if p.shape != (2,) or not np.isfinite(p).all():
            raise StartError(name, f"need two finite numbers X,Y, got {pos!r}")
        if np.any(np.abs(p) > lim):
            raise StartError(
                name, f"({p[0]:g}, {p[1]:g}) is outside the arena (|x|, |y| <= {lim:.3f} m)"
            )
    robot = np.asarray(start.robot)
    box = np.asarray(start.box)
    half = np.array([bh, bh])
    if circle_box_gap(robot, box, half) < r:
        raise StartError("robot", "overlaps the box")
    fo = np.asarray(cfg.fixed_obstacle_pos)
    fo_half = np.asarray(cfg.fixed_obstacle_size[:2]) / 2
    if circle_box_gap(robot, fo, fo_half) < r:
        raise StartError("robot", "overlaps the fixed obstacle")
    if np.all(np.abs(box - fo) < fo_half + half):
        raise StartError("box", "overlaps the fixed obstacle")
    if np.all(np.abs(np.asarray(start.goal) - fo) < fo_half + half):
        raise StartError("goal", "overlaps the fixed obstacle (the box could never get there)")


def _dyn_obstacle(
    cfg: ArenaConfig, rng: np.random.Generator, keep_clear: list[np.ndarray]
) -> tuple[tuple[float, float], float]:
    lim = cfg.wall_inner - cfg.dyn_obstacle_size[0] / 2 - 0.05
    fo = np.asarray(cfg.fixed_obstacle_pos)
    for _ in range(1000):
        p = rng.uniform(-lim, lim, size=2)
        if all(norm(p - q) > 1.2 for q in keep_clear) and norm(p - fo) > 0.8:
            return (float(p[0]), float(p[1])), float(rng.uniform(-np.pi, np.pi))
    raise RuntimeError("no free place for the dynamic obstacle")


def make_start(cfg: ArenaConfig, case: str, seed: int) -> Start:
    """A seeded start of ``case`` (see the module docstring)."""
    if case not in CASES:
        raise StartError("case", f"unknown case {case!r}; known: {', '.join(CASES)}")
    rng = np.random.default_rng(seed)
    cs = corners(cfg)
    if case == "middle-corner":
        robot = np.array([0.0, 0.0]) + rng.uniform(-0.2, 0.2, 2)
        box = np.array([0.0, 2.0]) + rng.uniform(-0.2, 0.2, 2)
        goal = np.asarray(cs[int(rng.integers(4))])
    else:
        i, j = rng.choice(4, size=2, replace=False)
        box = np.asarray(cs[int(i)])
        goal = np.asarray(cs[int(j)])
        ang = rng.uniform(-np.pi, np.pi)
        robot = rng.uniform(0.0, 0.5) * np.array([np.cos(ang), np.sin(ang)])
    dyn_pos, heading = _dyn_obstacle(cfg, rng, [robot, box, goal])
    start = Start(
        robot=(float(robot[0]), float(robot[1])),
        box=(float(box[0]), float(box[1])),
        goal=(float(goal[0]), float(goal[1])),
        dyn_pos=dyn_pos,
        dyn_heading=heading,
        dyn_speed=cfg.dyn_obstacle_speed,
    )
    validate_start(cfg, start)
    return start


def random_free_box_place(
    arena: ArenaConfig,
    rng: np.random.Generator,
    *,
    robot: np.ndarray | None = None,
    goal: np.ndarray | None = None,
    dyn_obstacle: np.ndarray | None = None,
    min_robot_distance: float = 1.0,
    min_goal_distance: float = 1.0,
) -> tuple[float, float]:
    """A box position (x, y) m clear of walls, fixed obstacle, robot, goal and obstacle.

    Raises:
        RuntimeError: no free place found in 1000 draws.
    """
    lim = arena.wall_inner - arena.box_half - 0.05
    robot_xy = np.zeros(2) if robot is None else np.asarray(robot[:2], dtype=np.float64)
    for _ in range(1000):
        p = rng.uniform(-lim, lim, size=2)
        if robot is not None and norm(p - robot_xy) < min_robot_distance:
            continue
        if goal is not None and norm(p - np.asarray(goal[:2])) < min_goal_distance:
            continue
        if dyn_obstacle is not None and norm(p - np.asarray(dyn_obstacle[:2])) < 0.7:
            continue
        start = Start(
            robot=(float(robot_xy[0]), float(robot_xy[1])),
            box=(float(p[0]), float(p[1])),
            goal=(float(p[0]), float(p[1])),
        )
        try:
            validate_start(arena, start)
        except StartError:
            continue
        return float(p[0]), float(p[1])
    raise RuntimeError("no free place for the box")
