"""Rotations and the paper's orientation metric, shared by every scenario (numpy only).

Quaternions are (w, x, y, z) as MuJoCo writes them; functions broadcast over
leading dimensions (for instance (K, T) rollout batches).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.numerics import norm
from ..core.scenario import FieldError
from ..core.types import Array

EPS = 1e-9
#: How far from 1 the norm of a quaternion in a request (a reset, a disturbance) may be.
QUAT_NORM_TOLERANCE = 1e-3


def unit_quat(quat: Array, field: str) -> tuple[Array, float]:
    """A request's quaternion w x y z (4,) and its norm; :class:`FieldError` naming
    ``field`` unless it is finite and of unit norm within :data:`QUAT_NORM_TOLERANCE`."""
    q = np.asarray(quat, dtype=np.float64)
    with np.errstate(over="ignore"):  # a huge one overflows to inf: not of unit norm
        n = float(norm(q)) if q.shape == (4,) and np.isfinite(q).all() else float("nan")
    if not abs(n - 1.0) <= QUAT_NORM_TOLERANCE:
        raise FieldError(field, f"quaternion must be 4 finite numbers of unit norm, |q| = {n:.6g}")
    return q, n


def yaw_of(quat: Array, field: str) -> float:
    """The yaw (rad) of a request's unit quaternion w x y z (the tilt dropped)."""
    q, n = unit_quat(quat, field)
    w, x, y, z = q / n
    return float(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def row_norm(x: Array) -> Array:
    """|x| over the last axis, (..., d) -> (...,): bit for bit ``np.linalg.norm(x, axis=-1)``
    (the same squares summed in the same order) and, for the short rows of the costs
    (d of 2 to 4, batches of about 1000), about three times faster."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] > 4:
        return np.asarray(np.linalg.norm(x, axis=-1))
    total = x[..., 0] * x[..., 0]
    for i in range(1, x.shape[-1]):
        total = total + x[..., i] * x[..., i]
    return np.asarray(np.sqrt(total))


def yaw_quat(yaw: float) -> Array:
    """The quaternion w x y z (4,) of a rotation by ``yaw`` rad about the world z axis."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def quat_y_axis(q: Array) -> Array:
    """Quaternions (..., 4) -> the body y axis in the world (..., 3): column 1 of
    :func:`quat_to_mat`, without building the whole matrix."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.maximum(row_norm(q)[..., None], EPS)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], -1)


def quat_to_mat(q: Array) -> Array:
    """Quaternions (..., 4) -> rotation matrices (..., 3, 3); column i is body axis i.

    The quaternions are normalised first, so sensor round-off is harmless.
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.maximum(row_norm(q)[..., None], EPS)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def phi_axes(u: Array, v: Array) -> Array:
    """The paper's symmetric orientation error (eq. ori_metric) between two frames.

    u, v: (..., 3, 3) rotation matrices whose columns are the frames' axes.
    phi = min_{i,j} (2 - |u_1 . v_i| - |u_2 . v_j|), in [0, 2]; 0 when two axes
    of the object coincide (up to sign) with axes of the goal.
    """
    dots = np.abs(np.einsum("...ai,...aj->...ij", u, v))  # (..., 3, 3): |u_i . v_j|
    out: Array = 2.0 - dots[..., 0, :].max(axis=-1) - dots[..., 1, :].max(axis=-1)
    return out
