"""Vectorised geometry helpers shared by the pick-place costs and observer (numpy only).

Quaternions are (w, x, y, z) as MuJoCo writes them; every function broadcasts
over leading dimensions (for instance (K, T) rollout batches).
"""

from __future__ import annotations

import numpy as np

from ..base import Array

EPS = 1e-9


def quat_to_mat(q: Array) -> Array:
    """Unit quaternions (..., 4) -> rotation matrices (..., 3, 3); column i is body axis i.

    The quaternions are normalised first, so sensor round-off is harmless.
    """
    q = np.asarray(q, dtype=float)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), EPS)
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


def quat_z_axis(q: Array) -> Array:
    """Unit quaternions (..., 4) -> the body z axis in the world (..., 3)."""
    return quat_to_mat(q)[..., :, 2]


def symmetric_orientation_error(q_u: Array, q_v: Array) -> Array:
    """The paper's orientation metric for symmetric objects (eq. ori_metric).

    ``phi = min_{i,j} (2 - |u_1 . v_i| - |u_2 . v_j|)`` for frames u, v given
    as quaternions (..., 4) (broadcast against each other); returns (...,),
    0 when two axes of u coincide (up to sign) with axes of v, at most 2.
    """
    ru, rv = quat_to_mat(q_u), quat_to_mat(q_v)
    # dots[..., a, b] = u_a . v_b
    dots = np.abs(np.einsum("...ia,...ib->...ab", ru, rv))
    return 2.0 - dots[..., 0, :].max(axis=-1) - dots[..., 1, :].max(axis=-1)


def abs_cosine(a: Array, b: Array) -> Array:
    """``|a . b| / (|a| |b|)`` over the last axis, (..., 3) x (..., 3) -> (...,), in [0, 1]."""
    num = np.abs(np.sum(a * b, axis=-1))
    den = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    return np.asarray(np.clip(num / np.maximum(den, EPS), 0.0, 1.0))


def point_segment_distance(p: Array, a: Array, b: Array) -> Array:
    """Distance from points ``p`` (..., 3) to the segments [a, b] (..., 3) (broadcast), (...,)."""
    ab = b - a
    t = np.sum((p - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), EPS)
    t = np.clip(t, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.asarray(np.linalg.norm(p - closest, axis=-1))
