"""The push-pull costs compiled: costs.py's push and pull (with the moving obstacle's
term) per sample and step, in numba.

As scenarios/pick_place/kernels.py: no temporaries, the GIL released (``nogil``) so
that the evaluator's threads cost their chunks at once, compiled once and cached on
disk, no ``fastmath`` (the same bits on every host). costs.py's numpy functions are the
reference a test holds these to (tests/scenarios/test_push_pull_costs.py).

Inputs: qpos (K, T, 5) [robot x, robot y, box x, box y, box yaw] (m, rad), ctrl (K, T, 3)
[vx, vy, suction]; output (K, T), added into.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba
import numpy as np

from ...core.types import Array

__all__ = ["Weights", "skill", "weights_of"]


class Weights(NamedTuple):
    """The weights of costs.CostWeights the kernel reads (same names) and the skill's
    geometry: the suction's ``touch`` and ``reach`` distances and the robot centre's
    bound ``lim`` (m)."""

    robot_box: float
    box_goal: float
    ori: float
    align_push: float
    align_pull: float
    act_pull: float
    act_pull_range: float
    dyn_obs: float
    suction: float
    room_pull: float
    room_pull_min: float
    goal_yaw: float
    touch: float
    reach: float
    lim: float


def weights_of(w: Any, touch: float, reach: float, lim: float) -> Weights:
    """The :class:`Weights` of a ``costs.CostWeights`` and a skill's geometry."""
    names = Weights._fields[:-3]
    return Weights._make([*(float(getattr(w, n)) for n in names), touch, reach, lim])


@numba.njit(cache=True, nogil=True)
def _room_1d(p: float, u: float, lim: float) -> float:  # pragma: no cover - compiled
    step = max(abs(u), 1e-9)
    return (lim - p if u > 0 else lim + p) / step


_A1 = numba.types.Array(numba.float64, 1, "A", readonly=True)
_A2 = numba.types.Array(numba.float64, 2, "A", readonly=True)
_A3 = numba.types.Array(numba.float64, 3, "A", readonly=True)
_W = numba.typeof(Weights._make(0.0 for _ in Weights._fields))
_SIG = numba.void(_A3, _A3, numba.boolean, _A1, _W, _A2, numba.float64[:, :])


@numba.njit(_SIG, cache=True, nogil=True)
def skill(
    q: Array, ctrl: Array, pull: bool, goal: Array, p: Weights, dyn: Array, out: Array
) -> None:  # pragma: no cover - compiled
    """Adds costs.push_cost (``pull`` False) or costs.pull_cost, plus the moving obstacle's
    term with ``dyn`` (T, 2) its predicted positions (m; none when ``p.dyn_obs`` is 0)."""
    half_pi = math.pi / 2
    for k in range(q.shape[0]):
        for t in range(q.shape[1]):
            px, py = q[k, t, 0], q[k, t, 1]
            ox, oy = q[k, t, 2], q[k, t, 3]
            rx, ry = px - ox, py - oy
            gx, gy = goal[0] - ox, goal[1] - oy
            d_ro = math.sqrt(rx * rx + ry * ry + 1e-12)
            d_og = math.sqrt(gx * gx + gy * gy + 1e-12)
            cos_t = (rx * gx + ry * gy) / (d_ro * d_og)
            cost = p.robot_box * d_ro + p.box_goal * d_og
            if p.ori:
                d = q[k, t, 4] - p.goal_yaw
                e = d - half_pi * np.rint(d * (2 / math.pi))
                cost += p.ori * (2.0 - 2.0 * math.cos(e))
            if not pull:
                cost += p.align_push * max(cos_t, 0.0)
            else:
                bx, by = -rx, -ry  # box - robot
                ux, uy = ctrl[k, t, 0], ctrl[k, t, 1]
                dist = math.sqrt(bx * bx + by * by + 1e-12)
                toward = (bx * ux + by * uy) / (dist * math.sqrt(ux * ux + uy * uy + 1e-12))
                act = p.act_pull * (max(toward, 0.0) if dist < p.act_pull_range else 0.0)
                frac = min(max((p.reach - dist) / (p.reach - p.touch), 0.0), 1.0)
                cost += p.align_pull * max(-cos_t, 0.0) + act + p.suction * ctrl[k, t, 2] * frac
                if p.room_pull:
                    if abs(px) > p.lim or abs(py) > p.lim:
                        room = 0.0
                    else:
                        room = max(
                            min(_room_1d(px, rx / dist, p.lim), _room_1d(py, ry / dist, p.lim)),
                            0.0,
                        )
                    cost += p.room_pull * max(p.room_pull_min - room, 0.0)
            if p.dyn_obs != 0:
                dx, dy = px - dyn[t, 0], py - dyn[t, 1]
                cost += p.dyn_obs * math.exp(-math.sqrt(dx * dx + dy * dy + 1e-12))
            out[k, t] += cost
