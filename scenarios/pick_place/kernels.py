"""The pick-place costs compiled: costs.py's formulas per sample and step, in numba.

Each kernel adds one term into ``out`` (K, T) from the rollouts' sensordata
(K, T, nsensor), qpos and qvel, one sample and step at a time: no temporaries and no
Python between the terms, and the GIL released (``nogil``) so that the evaluator's
threads cost their chunks of a batch at once. Compiled once and cached on disk
(``cache=True``); the scenario compiles them when it is built, never on the control
path. No ``fastmath``: the order of every sum is the source's, so the results are
the same on every host (core/numerics.py). costs.py's numpy functions are the
reference: tests/scenarios/test_pick_place_kernels.py holds these to them on random
states.

Units: metres, radians, seconds; costs are unitless.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba
import numpy as np

from ...core.types import Array, SensorLayout
from .scene import (
    SENSOR_ARM_POINTS,
    SENSOR_CUBE_A_POS,
    SENSOR_CUBE_A_QUAT,
    SENSOR_CUBE_B_POS,
    SENSOR_CUBE_B_QUAT,
    SENSOR_EE_POS,
    SENSOR_EE_QUAT,
    SENSOR_EE_ZAXIS,
    SENSOR_FINGER_LEFT_POS,
    SENSOR_FINGER_RIGHT_POS,
)

__all__ = [
    "Sensors",
    "Weights",
    "collision",
    "pick",
    "place",
    "preplace",
    "reach_side",
    "reach_top",
    "sensors_of",
    "weights_of",
]

EPS = 1e-9
_jit = numba.njit(cache=True, nogil=True)


class Sensors(NamedTuple):
    """Where each sensor the costs read starts in sensordata (its first index)."""

    ee_pos: int
    ee_quat: int
    ee_zaxis: int
    tip_left: int
    tip_right: int
    cube_a_pos: int
    cube_a_quat: int
    cube_b_pos: int
    cube_b_quat: int
    elbow: int
    wrist: int
    flange: int


class Weights(NamedTuple):
    """The weights and sizes of costs.CostWeights the kernels read (same names)."""

    reach: float
    tilt: float
    face: float
    reach_offset: float
    reach_slow: float
    reach_hover: float
    reach_hover_height: float
    reach_near: float
    reach_hover_far: float
    reach_slow_scale: float
    gripper: float
    pick_reach: float
    pick_still: float
    preplace_dist: float
    preplace_ori: float
    preplace_hold: float
    preplace_height: float
    preplace_lift: float
    preplace_hover: float
    preplace_near: float
    preplace_ori_near: float
    place: float
    cube_edge: float
    max_gap: float
    stick: float
    stick_scale: float
    stick_radius: float
    stick_shadow: float
    arm_radius: float
    hand_half_width: float
    hand_back: float
    hand_radius: float
    side_gate_near: float
    side_gate_dead: float
    side_guide: float
    side_guide_fade: float
    obstacle: float
    obstacle_scale: float
    table: float
    table_scale: float
    table_top: float
    limits: float
    limit_margin: float
    joint_speed: float


# Kernel argument types: arrays of any layout (the rollouts' outputs are strided views),
# the inputs read-only (a writable array passes too), so that each kernel has one
# compiled version, made (or read from the cache) at import.
_A1 = numba.types.Array(numba.float64, 1, "A", readonly=True)
_A2 = numba.types.Array(numba.float64, 2, "A", readonly=True)
_A3 = numba.types.Array(numba.float64, 3, "A", readonly=True)
_OUT = numba.float64[:, :]
_F = numba.float64
_S = numba.typeof(Sensors(*range(12)))
_W = numba.typeof(Weights(*(0.0 for _ in Weights._fields)))


def _kernel(*args: object) -> Any:
    """Compile a kernel for one signature (void: it adds into its last argument)."""
    return numba.njit(numba.void(*args), cache=True, nogil=True)


def weights_of(w: object) -> Weights:
    """The :class:`Weights` of a ``costs.CostWeights`` (read by field name)."""
    return Weights(*(float(getattr(w, name)) for name in Weights._fields))


def sensors_of(layout: SensorLayout) -> Sensors:
    """The :class:`Sensors` of a rollout model's sensor layout."""
    names = (
        SENSOR_EE_POS,
        SENSOR_EE_QUAT,
        SENSOR_EE_ZAXIS,
        SENSOR_FINGER_LEFT_POS,
        SENSOR_FINGER_RIGHT_POS,
        SENSOR_CUBE_A_POS,
        SENSOR_CUBE_A_QUAT,
        SENSOR_CUBE_B_POS,
        SENSOR_CUBE_B_QUAT,
        *SENSOR_ARM_POINTS,
    )
    return Sensors(*(int(layout.slices[n].start) for n in names))


# -- small vector helpers: 3-vectors as tuples (values, no array views in the loops) ------

V3 = tuple[float, float, float]


@_jit
def _v3(s: Array, k: int, t: int, i: int) -> V3:  # pragma: no cover - compiled
    """The 3-vector at s[k, t, i : i + 3]."""
    return (s[k, t, i], s[k, t, i + 1], s[k, t, i + 2])


@_jit
def _sub(a: V3, b: V3) -> V3:  # pragma: no cover - compiled
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@_jit
def _add(a: V3, b: V3) -> V3:  # pragma: no cover - compiled
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@_jit
def _scale(a: V3, x: float) -> V3:  # pragma: no cover - compiled
    return (a[0] * x, a[1] * x, a[2] * x)


@_jit
def _dot(a: V3, b: V3) -> float:  # pragma: no cover - compiled
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@_jit
def _norm(a: V3) -> float:  # pragma: no cover - compiled
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@_jit
def _clip(x: float, lo: float, hi: float) -> float:  # pragma: no cover - compiled
    return min(max(x, lo), hi)


@_jit
def _axes(s: Array, k: int, t: int, i: int) -> tuple[V3, V3, V3]:  # pragma: no cover
    """The body axes x, y, z (the rotation matrix's columns) of the quaternion w x y z at
    s[k, t, i : i + 4], normalised first (rotations.quat_to_mat)."""
    q0, q1, q2, q3 = s[k, t, i], s[k, t, i + 1], s[k, t, i + 2], s[k, t, i + 3]
    n = max(math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3), EPS)
    w, x, y, z = q0 / n, q1 / n, q2 / n, q3 / n
    ax = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    ay = (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x))
    az = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    return ax, ay, az


@_jit
def _speed(s: Array, k: int, t: int, ee: int, dt: float) -> float:  # pragma: no cover
    """The grasp point's speed at step t by finite differences (step 0 takes step 1's)."""
    a = t - 1 if t > 0 else 0
    return _norm(_sub(_v3(s, k, a + 1, ee), _v3(s, k, a, ee))) / dt


@_jit
def _opening(s: Array, k: int, t: int, ix: Sensors, max_gap: float) -> float:  # pragma: no cover
    """The fingertip gap over the full opening, 0 closed .. 1 open."""
    gap = _norm(_sub(_v3(s, k, t, ix.tip_left), _v3(s, k, t, ix.tip_right)))
    return _clip(gap / max_gap, 0.0, 1.0)


@_jit
def _closest(p0: V3, p1: V3, q0: V3, q1: V3) -> tuple[float, float]:  # pragma: no cover
    """Parameters (s, t) in [0, 1] of the closest points of segments [p0, p1], [q0, q1]
    (geometry.segment_segment_closest)."""
    d1 = _sub(p1, p0)
    d2 = _sub(q1, q0)
    r = _sub(p0, q0)
    a = _dot(d1, d1)
    e = _dot(d2, d2)
    f = _dot(d2, r)
    c = _dot(d1, r)
    b = _dot(d1, d2)
    denom = a * e - b * b
    s = _clip((b * f - c * e) / max(denom, EPS), 0.0, 1.0) if denom > EPS else 0.0
    t = (b * s + f) / max(e, EPS)
    t_c = _clip(t, 0.0, 1.0)
    if t != t_c:
        s = _clip((b * t_c - c) / max(a, EPS), 0.0, 1.0)
    return s, t_c


@_jit
def _lerp(a: V3, b: V3, x: float) -> V3:  # pragma: no cover - compiled
    """a + x (b - a)."""
    return _add(a, _scale(_sub(b, a), x))


@_jit
def _point_box(p: V3, boxes: Array, j: int) -> float:  # pragma: no cover - compiled
    """Signed distance from p to box j of ``boxes`` (B, 6: centre, half extents)."""
    out2 = 0.0
    inside = -np.inf
    for i in range(3):
        q = abs(p[i] - boxes[j, i]) - boxes[j, 3 + i]
        inside = max(inside, q)
        if q > 0.0:
            out2 += q * q
    return math.sqrt(out2) + min(inside, 0.0)


# -- the task terms -----------------------------------------------------------------------


@_jit
def _reach_common(
    s: Array, k: int, t: int, ix: Sensors, psi: float, dt: float, p: Weights
) -> tuple[float, V3]:  # pragma: no cover - compiled
    """The reach terms both grasps share (tilt, face alignment, arrival at rest) and the
    offset of the grasp point from the reach target."""
    target = _add(_v3(s, k, t, ix.cube_a_pos), (0.0, 0.0, p.reach_offset))
    offset = _sub(_v3(s, k, t, ix.ee_pos), target)
    ax, ay, az = _axes(s, k, t, ix.cube_a_quat)
    z_ee = _v3(s, k, t, ix.ee_zaxis)
    cos = _clip(abs(_dot(z_ee, az)) / max(_norm(z_ee) * _norm(az), EPS), 0.0, 1.0)
    slow = _speed(s, k, t, ix.ee_pos, dt) * math.exp(-_norm(offset) / p.reach_slow_scale)
    cost = p.tilt * abs(cos - psi) + p.reach_slow * slow
    if p.face > 0:
        _, y_ee, _ = _axes(s, k, t, ix.ee_quat)
        best = max(abs(_dot(y_ee, ax)), abs(_dot(y_ee, ay)), abs(_dot(y_ee, az)))
        cost += p.face * (1.0 - best)
    return cost, offset


@_kernel(_A3, _S, _F, _F, _W, _OUT)
def reach_top(
    s: Array, ix: Sensors, psi: float, dt: float, p: Weights, out: Array
) -> None:  # pragma: no cover - compiled
    """Adds costs.reach_cost without a side grasp (the top grasp's hover gate)."""
    for k in range(s.shape[0]):
        for t in range(s.shape[1]):
            cost, offset = _reach_common(s, k, t, ix, psi, dt, p)
            xy = math.sqrt(offset[0] * offset[0] + offset[1] * offset[1]) / p.reach_near
            gate = p.reach_hover * _clip(xy, 0.0, 1.0)
            if p.reach_hover_far > 0:
                gate = gate + p.reach_hover_far * _clip(xy - 1.0, 0.0, 1.0)
            target_z = s[k, t, ix.cube_a_pos + 2] + p.reach_offset
            low = max(target_z + p.reach_hover_height - s[k, t, ix.ee_pos + 2], 0.0)
            out[k, t] += cost + p.reach * _norm(offset) + psi * gate * low


@_kernel(_A3, _A3, _S, _F, _F, _W, _A1, _F, _A1, _A1, _OUT)
def reach_side(
    s: Array,
    qpos: Array,
    ix: Sensors,
    psi: float,
    dt: float,
    p: Weights,
    approach: Array,
    standoff: float,
    q_grasp: Array,
    q_pre: Array,
    out: Array,
) -> None:  # pragma: no cover - compiled
    """Adds costs.reach_cost with a planned side grasp (costs.side_approach's funnel
    through the pre-grasp point and its joint-space guide)."""
    back = (-approach[0], -approach[1], -approach[2])
    n = q_grasp.shape[0]
    for k in range(s.shape[0]):
        for t in range(s.shape[1]):
            cost, offset = _reach_common(s, k, t, ix, psi, dt, p)
            along = _dot(offset, back)
            off_line = _norm(_sub(offset, _scale(back, along)))
            f = _clip((off_line - p.side_gate_dead) / p.side_gate_near, 0.0, 1.0)
            via_pre = _norm(_sub(offset, _scale(back, standoff))) + standoff
            funnel = (1.0 - f) * _norm(offset) + f * via_pre
            lam = _clip(along / standoff, 0.0, 1.0)
            fade = _clip(off_line / p.side_guide_fade, 0.0, 1.0)
            sq = 0.0
            for j in range(n):
                d = qpos[k, t, j] - (q_grasp[j] + lam * (q_pre[j] - q_grasp[j]))
                sq += d * d
            out[k, t] += cost + p.reach * funnel + p.side_guide * (fade * sq)


@_kernel(_A3, _S, _F, _W, _OUT)
def pick(s: Array, ix: Sensors, dt: float, p: Weights, out: Array) -> None:  # pragma: no cover
    """Adds costs.pick_cost: close the gripper with the grasp point at rest on the target."""
    for k in range(s.shape[0]):
        for t in range(s.shape[1]):
            target = _add(_v3(s, k, t, ix.cube_a_pos), (0.0, 0.0, p.reach_offset))
            dist = _norm(_sub(_v3(s, k, t, ix.ee_pos), target))
            opening = _opening(s, k, t, ix, p.max_gap)
            speed = _speed(s, k, t, ix.ee_pos, dt)
            out[k, t] += p.gripper * opening + p.pick_reach * dist + p.pick_still * speed


@_kernel(_A3, _S, _W, _OUT)
def preplace(s: Array, ix: Sensors, p: Weights, out: Array) -> None:  # pragma: no cover
    """Adds costs.preplace_cost: cube A to the pre-place point over B, turned like B, held,
    carried over B's top."""
    for k in range(s.shape[0]):
        for t in range(s.shape[1]):
            a = _v3(s, k, t, ix.cube_a_pos)
            target = _add(_v3(s, k, t, ix.cube_b_pos), (0.0, 0.0, p.preplace_height))
            dist = _norm(_sub(a, target))
            u0, u1, _ = _axes(s, k, t, ix.cube_a_quat)
            v0, v1, v2 = _axes(s, k, t, ix.cube_b_quat)
            best0 = max(abs(_dot(u0, v0)), abs(_dot(u0, v1)), abs(_dot(u0, v2)))
            best1 = max(abs(_dot(u1, v0)), abs(_dot(u1, v1)), abs(_dot(u1, v2)))
            ori = 2.0 - best0 - best1
            hold = _opening(s, k, t, ix, p.max_gap)
            away = math.sqrt((a[0] - target[0]) ** 2 + (a[1] - target[1]) ** 2) / p.preplace_near
            if p.preplace_ori_near > 0:
                away = max(away, ori / p.preplace_ori_near)
            away = _clip(away, 0.0, 1.0)
            low = max(target[2] + p.preplace_hover - a[2], 0.0)
            out[k, t] += (
                p.preplace_dist * dist
                + p.preplace_ori * ori
                + p.preplace_hold * hold
                + p.preplace_lift * away * low
            )


@_kernel(_A3, _S, _W, _OUT)
def place(s: Array, ix: Sensors, p: Weights, out: Array) -> None:  # pragma: no cover
    """Adds costs.place_cost: open the gripper with cube A kept on B's top."""
    for k in range(s.shape[0]):
        for t in range(s.shape[1]):
            target = _add(_v3(s, k, t, ix.cube_b_pos), (0.0, 0.0, p.cube_edge))
            dist = _norm(_sub(_v3(s, k, t, ix.cube_a_pos), target))
            opening = _opening(s, k, t, ix, p.max_gap)
            out[k, t] += p.gripper * (1.0 - opening) + p.place * dist


# -- the action-independent term ----------------------------------------------------------


@_jit
def _stick_term(
    start: V3,
    end: V3,
    radius: float,
    a: V3,
    b: V3,
    u: V3,
    speed: float,
    moving: bool,
    p: Weights,
) -> float:  # pragma: no cover - compiled
    """One capsule's stick term: stick exp(-clear / scale), weighted in the stick's shadow
    (costs.stick_gap)."""
    sc, tc = _closest(start, end, a, b)
    gap = _norm(_sub(_lerp(start, end, sc), _lerp(a, b, tc)))
    weight = 1.0
    if moving:

        def flat(x: V3) -> V3:
            return _sub(x, _scale(u, _dot(x, u)))

        s2, t2 = _closest(flat(start), flat(end), flat(a), flat(b))
        near = _lerp(start, end, s2)
        ahead = _dot(_sub(near, _scale(_add(a, b), 0.5)), u)
        if ahead > 0:
            gap = _norm(flat(_sub(near, _lerp(a, b, t2))))
            weight = math.exp(-ahead / (speed * p.stick_shadow))
    clear = max(gap - radius - p.stick_radius, 0.0)
    return p.stick * (weight * math.exp(-clear / p.stick_scale))


@_kernel(_A3, _A3, _A3, _S, _F, _W, _A1, _A2, _A1, _A2, _OUT)
def collision(
    s: Array,
    qpos: Array,
    qvel: Array,
    ix: Sensors,
    dt: float,
    p: Weights,
    stick: Array,
    boxes: Array,
    radii: Array,
    limits: Array,
    out: Array,
) -> None:  # pragma: no cover - compiled
    """Adds costs.collision_cost: the stick (``stick`` (10,): 1 if known, its centre (3)
    and velocity (3) now and its half axis (3); none if ``stick[0]`` is 0), the table,
    the shelf's ``boxes`` (B, 6: centre, half extents) with the clearance points'
    ``radii`` (8,), the joint limits (n, 2) and the joint speeds."""
    pos = (stick[1], stick[2], stick[3])
    vel = (stick[4], stick[5], stick[6])
    half = (stick[7], stick[8], stick[9])
    speed = _norm(vel)
    has_stick = stick[0] > 0 and p.stick > 0
    moving = p.stick_shadow > 0 and speed > 1e-9
    u = _scale(vel, 1.0 / speed) if speed > 1e-9 else (0.0, 0.0, 0.0)
    has_boxes = boxes.shape[0] > 0 and p.obstacle > 0
    n_lim = limits.shape[0]
    for k in range(s.shape[0]):
        for t in range(s.shape[1]):
            cost = 0.0
            elbow, wrist = _v3(s, k, t, ix.elbow), _v3(s, k, t, ix.wrist)
            flange, ee = _v3(s, k, t, ix.flange), _v3(s, k, t, ix.ee_pos)
            tip_l, tip_r = _v3(s, k, t, ix.tip_left), _v3(s, k, t, ix.tip_right)
            if has_stick or has_boxes:
                _, y_ee, z_ee = _axes(s, k, t, ix.ee_quat)
                centre = _sub(ee, _scale(z_ee, p.hand_back))
                across = _scale(y_ee, p.hand_half_width)
                if has_stick:
                    c = _add(pos, _scale(vel, (t + 1) * dt))
                    a, b = _sub(c, half), _add(c, half)
                    r = p.arm_radius
                    cost += _stick_term(elbow, wrist, r, a, b, u, speed, moving, p)
                    cost += _stick_term(wrist, flange, r, a, b, u, speed, moving, p)
                    cost += _stick_term(flange, ee, r, a, b, u, speed, moving, p)
                    hand_a, hand_b = _sub(centre, across), _add(centre, across)
                    cost += _stick_term(hand_a, hand_b, p.hand_radius, a, b, u, speed, moving, p)
                    cost += _stick_term(tip_l, tip_l, 0.0, a, b, u, speed, moving, p)
                    cost += _stick_term(tip_r, tip_r, 0.0, a, b, u, speed, moving, p)
                if has_boxes:
                    pts = (
                        elbow,
                        _scale(_add(elbow, wrist), 0.5),
                        wrist,
                        flange,
                        ee,
                        centre,
                        _sub(centre, across),
                        _add(centre, across),
                    )
                    total = 0.0
                    for j in range(8):
                        d = np.inf
                        for bi in range(boxes.shape[0]):
                            d = min(d, _point_box(pts[j], boxes, bi))
                        total += math.exp(-max(d - radii[j], 0.0) / p.obstacle_scale)
                    cost += p.obstacle * total
            if p.table > 0:
                left = math.exp(-max(tip_l[2] - p.table_top, 0.0) / p.table_scale)
                right = math.exp(-max(tip_r[2] - p.table_top, 0.0) / p.table_scale)
                cost += p.table * (left + right)
            if p.limits > 0:
                m = 0.0
                for j in range(n_lim):
                    q = qpos[k, t, j]
                    room = min(q - limits[j, 0], limits[j, 1] - q)
                    m += max(p.limit_margin - room, 0.0)
                cost += p.limits * (m / p.limit_margin)
            if p.joint_speed > 0:
                sq = 0.0
                for j in range(n_lim):
                    sq += qvel[k, t, j] ** 2
                cost += p.joint_speed * sq
            out[k, t] += cost
