"""Push-pull cost functions (paper Sec. V-A, eq. C_push, C_pull, C_dyn_obs, phi).

Every cost reads the rollout model's qpos [robot x, robot y, box x, box y, box yaw] and
ctrl [vx, vy, suction] through ``Trajectory`` and returns (K, T) step costs. The terms,
which are the paper's and which ours, and why: docs/scenarios.md, "Push-pull costs";
the weights: :class:`CostWeights`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ...core.numerics import exp
from ...core.types import Array, CostSpec, EnvState, Trajectory
from . import kernels
from .config import ArenaConfig
from .geometry import phi_planar

ROBOT = slice(0, 2)
BOX = slice(2, 4)
YAW = 4


class CostWeights(BaseModel):
    """Weights of the push-pull costs (the same for every skill); each field's description
    says what it weighs, its unit and where its value comes from (docs/scenarios.md)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    robot_box: float = Field(
        default=3.0,
        ge=0,
        description="C_dist(R, O): per m of robot-box centre distance (paper eq. C_push, C_pull;"
        " reference 3)",
    )
    box_goal: float = Field(
        default=30.0,
        ge=0,
        description="C_dist(O, G): per m of box-goal distance (paper eq. C_push, C_pull;"
        " reference 3 x 10)",
    )
    ori: float = Field(
        default=3.0,
        ge=0,
        description="C_ori(O, G): per unit of phi(box, goal) about z, 0..2 (paper eq. phi;"
        " the reference has the term, its weight is not recorded: ours)",
    )
    align_push: float = Field(
        default=5.0,
        ge=0,
        description="C_align_push: per unit of h(cos theta), the robot not behind the box"
        " (paper eq. C_align_push; reference 1, ours 5: with 1 a robot on the wrong side"
        " near a corner stayed)",
    )
    align_pull: float = Field(
        default=7.0,
        ge=0,
        description="C_align_pull: per unit of h(-cos theta), the robot not between box and"
        " goal (paper eq. C_align_pull; reference 7)",
    )
    act_pull: float = Field(
        default=1.8,
        ge=0,
        description="C_act_pull: per unit of h(cos) of the command towards the box, within"
        " act_pull_range (paper eq. C_act_pull; reference 3 x 0.6)",
    )
    act_pull_range: float = Field(
        default=0.5,
        gt=0,
        description="robot-box centre distance within which C_act_pull acts, m (the"
        " reference's gate; the paper's formula has none)",
    )
    dyn_obs: float = Field(
        default=20.0,
        ge=0,
        description="C_dyn_obs: per unit of exp(-|p_R - p_D,pred| / 1 m), the obstacle"
        " predicted at constant velocity (paper eq. C_dyn_obs; weight ours, the reference's"
        " is not recorded)",
    )
    suction: float = Field(
        default=15.0,
        ge=0,
        description="C_suction, pull only: per unit of suction command times the share of"
        " the suction force acting at that distance (ours, a control cost as paper eq. 7"
        " allows)",
    )
    room_pull: float = Field(
        default=20.0,
        ge=0,
        description="C_room_pull, pull only: per m of room behind the robot lacking below"
        " room_pull_min (ours: a pull wedged in a corner)",
    )
    room_pull_min: float = Field(
        default=0.8,
        gt=0,
        description="room behind the robot (to the walls) a pull needs, m (ours)",
    )
    goal_yaw: float = Field(
        default=0.0,
        description="the goal frame's yaw that C_ori measures against, rad (paper eq. phi's"
        " Sigma_G; the reference's goal is axis-aligned)",
    )


def _norm(x: Array, y: Array) -> Array:
    """sqrt(x^2 + y^2 + 1e-12), elementwise: the (never zero) length of (x, y)."""
    out: Array = np.sqrt(x * x + y * y + 1e-12)
    return out


def _common(traj: Trajectory, goal: Array, w: CostWeights) -> tuple[Array, Array]:
    """(dist + ori cost, cos theta), both (K, T).

    Written per component on (K, T) arrays (no (K, T, 2) temporaries): the
    costs run every controller iteration on every sample.
    """
    q = traj.qpos
    ox, oy = q[..., BOX.start], q[..., BOX.start + 1]
    rx, ry = q[..., ROBOT.start] - ox, q[..., ROBOT.start + 1] - oy
    gx, gy = goal[0] - ox, goal[1] - oy
    d_ro = _norm(rx, ry)
    d_og = _norm(gx, gy)
    cos_t = (rx * gx + ry * gy) / (d_ro * d_og)
    base = w.robot_box * d_ro
    base += w.box_goal * d_og
    if w.ori:
        base += w.ori * phi_planar(q[..., YAW], w.goal_yaw)
    return base, cos_t


def push_cost(traj: Trajectory, goal: Array, w: CostWeights) -> Array:
    """C_push = C_dist(R,O) + C_dist(O,G) + C_ori(O,G) + C_align_push: (K, T)."""
    base, cos_t = _common(traj, goal, w)
    out: Array = base + w.align_push * np.maximum(cos_t, 0.0)
    return out


def suction_fraction(dist: Array, touch: float, reach: float) -> Array:
    """Share of the suction force acting at centre distance ``dist`` (m): 1 at
    ``touch`` or closer, falling linearly to 0 at ``reach`` (as the actuator)."""
    out: Array = np.clip((reach - dist) / (reach - touch), 0.0, 1.0)
    return out


def _room_1d(p: Array, u: Array, lim: float) -> Array:
    """How far (m) a coordinate ``p`` can go at rate ``u`` per metre before |p| > lim."""
    step = np.maximum(np.abs(u), 1e-9)
    out: Array = np.where(u > 0, lim - p, lim + p) / step
    return out


def room_behind(px: Array, py: Array, ux: Array, uy: Array, lim: float) -> Array:
    """How far (m) the point (px, py) can go along the unit direction (ux, uy) before it
    leaves the square |x|, |y| <= ``lim`` (0 if it is outside): same shape as ``px``."""
    room = np.maximum(np.minimum(_room_1d(px, ux, lim), _room_1d(py, uy, lim)), 0.0)
    out: Array = np.where((np.abs(px) > lim) | (np.abs(py) > lim), 0.0, room)
    return out


def room_pull_cost(q: Array, rx: Array, ry: Array, d: Array, w: CostWeights, lim: float) -> Array:
    """C_room_pull = w h(room_pull_min - room), the room behind the robot along
    (rx, ry) / d = p_R - p_O over its length, the robot's centre bounded by ``lim``: (K, T)."""
    room = room_behind(q[..., ROBOT.start], q[..., ROBOT.start + 1], rx / d, ry / d, lim)
    out: Array = w.room_pull * np.maximum(w.room_pull_min - room, 0.0)
    return out


def pull_cost(
    traj: Trajectory,
    goal: Array,
    w: CostWeights,
    touch: float = 0.4,
    reach: float = 0.56,
    lim: float = 3.75,
) -> Array:
    """C_pull = C_dist(R,O) + C_dist(O,G) + C_ori + C_align_pull + C_act_pull + C_suction
    + C_room_pull.

    ``lim`` (m) bounds the robot's centre (the walls' inner faces less its radius).
    Returns (K, T) step costs.
    """
    base, cos_t = _common(traj, goal, w)
    q = traj.qpos
    ox = q[..., BOX.start] - q[..., ROBOT.start]
    oy = q[..., BOX.start + 1] - q[..., ROBOT.start + 1]
    ux, uy = traj.ctrl[..., 0], traj.ctrl[..., 1]
    d = _norm(ox, oy)
    toward = (ox * ux + oy * uy) / (d * _norm(ux, uy))
    act = w.act_pull * np.where(d < w.act_pull_range, np.maximum(toward, 0.0), 0.0)
    effort = w.suction * traj.ctrl[..., 2] * suction_fraction(d, touch, reach)
    out: Array = base + w.align_pull * np.maximum(-cos_t, 0.0) + act + effort
    if w.room_pull:
        out += room_pull_cost(q, -ox, -oy, d, w, lim)
    return out


def dyn_prediction(traj: Trajectory, env: EnvState) -> Array | None:
    """The moving obstacle after each step at constant velocity, p_D + v_D (t + 1) dt:
    (T, 2) m; None if the environment does not know it."""
    if "dyn_pos" not in env.values:
        return None
    T = traj.qpos.shape[1]
    steps = (np.arange(T, dtype=np.float64) + 1.0) * traj.dt
    pos = np.asarray(env.values["dyn_pos"], dtype=np.float64)[:2]
    vel = np.asarray(env.values.get("dyn_vel", np.zeros(2)), dtype=np.float64)[:2]
    return np.asarray(pos + steps[:, None] * vel)


def dyn_obstacle_cost(traj: Trajectory, env: EnvState, w: CostWeights) -> Array:
    """w exp(-|p_R - p_D,pred(t)|) with p_D,pred(t) = p_D + v_D (t + 1) dt: (K, T)."""
    pred = dyn_prediction(traj, env)
    if w.dyn_obs == 0 or pred is None:
        return np.zeros(traj.qpos.shape[:2])
    q = traj.qpos
    dist = _norm(q[..., ROBOT.start] - pred[:, 0], q[..., ROBOT.start + 1] - pred[:, 1])
    out: Array = w.dyn_obs * exp(-dist)
    return out


@dataclass(frozen=True)
class SkillCost:
    """The CostFn of push or pull towards ``goal`` (m), with its term breakdown; ``touch``
    and ``reach`` are the suction's centre distances (m), ``lim`` bounds the robot's
    centre (m, :func:`pull_cost`)."""

    kind: str
    goal: Array
    weights: CostWeights
    touch: float
    reach: float
    lim: float

    @cached_property
    def _w(self) -> kernels.Weights:
        return kernels.weights_of(self.weights, self.touch, self.reach, self.lim)

    def __call__(self, traj: Trajectory, env: EnvState) -> Array:
        """(K, T) step costs of ``traj``, by the compiled kernel (kernels.py)."""
        pred = dyn_prediction(traj, env)
        w = self._w if pred is not None else self._w._replace(dyn_obs=0.0)
        dyn = pred if pred is not None else np.zeros((traj.qpos.shape[1], 2))
        out = np.zeros(traj.qpos.shape[:2])
        kernels.skill(traj.qpos, traj.ctrl, self.kind == "pull", self.goal, w, dyn, out)
        return out

    def reference(self, traj: Trajectory, env: EnvState) -> Array:
        """The same by the numpy formulas (push_cost / pull_cost + dyn_obstacle_cost)."""
        if self.kind == "push":
            task = push_cost(traj, self.goal, self.weights)
        else:
            task = pull_cost(traj, self.goal, self.weights, self.touch, self.reach, self.lim)
        out: Array = task + dyn_obstacle_cost(traj, env, self.weights)
        return out

    def terms(self, traj: Trajectory, env: EnvState) -> dict[str, Array]:
        """The cost split into its weighted terms, ``{term: (K, T)}``; they add up to
        :meth:`__call__` (written apart from it, which runs on every sample of every
        iteration; a test keeps the two equal)."""
        w = self.weights
        q = traj.qpos
        ox, oy = q[..., BOX.start], q[..., BOX.start + 1]
        rx, ry = q[..., ROBOT.start] - ox, q[..., ROBOT.start + 1] - oy
        gx, gy = self.goal[0] - ox, self.goal[1] - oy
        d_ro, d_og = _norm(rx, ry), _norm(gx, gy)
        cos_t = (rx * gx + ry * gy) / (d_ro * d_og)
        out: dict[str, Array] = {"robot_box": w.robot_box * d_ro, "box_goal": w.box_goal * d_og}
        if w.ori:
            out["ori"] = w.ori * phi_planar(q[..., YAW], w.goal_yaw)
        if self.kind == "push":
            out["align_push"] = w.align_push * np.maximum(cos_t, 0.0)
        else:
            ux, uy = traj.ctrl[..., 0], traj.ctrl[..., 1]
            toward = (-rx * ux - ry * uy) / (d_ro * _norm(ux, uy))
            near = d_ro < w.act_pull_range
            out["align_pull"] = w.align_pull * np.maximum(-cos_t, 0.0)
            out["act_pull"] = w.act_pull * np.where(near, np.maximum(toward, 0.0), 0.0)
            fraction = suction_fraction(d_ro, self.touch, self.reach)
            out["suction"] = w.suction * traj.ctrl[..., 2] * fraction
            if w.room_pull:
                out["room_pull"] = room_pull_cost(q, rx, ry, d_ro, w, self.lim)
        out["dyn_obs"] = dyn_obstacle_cost(traj, env, w)
        return out


@dataclass(frozen=True)
class Skill:
    """A cost function with the control bounds of its skill.

    u_min / u_max bound [vx, vy, suction]: pushing never sucks, pulling always
    does (the paper simulates a suction force while pulling).
    """

    cost: SkillCost
    u_min: tuple[float, ...]
    u_max: tuple[float, ...]


SKILLS = ("push", "pull")


def _goal_of(params: Mapping[str, Any]) -> Array:
    goal = params.get("goal")
    if goal is None:
        raise KeyError("cost params need 'goal': [x, y] in metres")
    g = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
    if g.shape != (2,) or not np.isfinite(g).all():
        raise ValueError(f"goal must be two finite numbers, got {goal!r}")
    return g


def build_skill(spec: CostSpec, weights: CostWeights, arena: ArenaConfig) -> Skill:
    """The Skill for ``push(obj, goal)`` or ``pull(obj, goal)``; raises on other names.

    The arena gives the speed bound and the suction's reach (for its effort).
    """
    if spec.action not in SKILLS:
        raise KeyError(f"unknown push-pull action {spec.action!r}; known: {', '.join(SKILLS)}")
    goal = _goal_of(spec.params)
    suction = 0.0 if spec.action == "push" else 1.0
    v = arena.speed_limit
    touch = arena.robot_radius + arena.box_half
    return Skill(
        cost=SkillCost(
            spec.action,
            goal,
            weights,
            touch,
            arena.suction_reach,
            arena.wall_inner - arena.robot_radius,
        ),
        u_min=(-v, -v, suction),
        u_max=(v, v, suction),
    )
