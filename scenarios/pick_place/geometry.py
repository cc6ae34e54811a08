"""Vectorised geometry helpers shared by the pick-place costs and observer (numpy only).

Quaternions are (w, x, y, z) as MuJoCo writes them; every function broadcasts
over leading dimensions (for instance (K, T) rollout batches).
"""

from __future__ import annotations

import numpy as np

from ..base import Array
from ..rotations import EPS, phi_axes, quat_to_mat

__all__ = [
    "EPS",
    "abs_cosine",
    "point_segment_distance",
    "quat_to_mat",
    "quat_z_axis",
    "symmetric_orientation_error",
]


def quat_z_axis(q: Array) -> Array:
    """Unit quaternions (..., 4) -> the body z axis in the world (..., 3)."""
    return quat_to_mat(q)[..., :, 2]


def symmetric_orientation_error(q_u: Array, q_v: Array) -> Array:
    """The paper's orientation metric for symmetric objects (eq. ori_metric).

    ``phi = min_{i,j} (2 - |u_1 . v_i| - |u_2 . v_j|)`` for frames u, v given
    as quaternions (..., 4) (broadcast against each other); returns (...,),
    0 when two axes of u coincide (up to sign) with axes of v, at most 2.
    """
    return phi_axes(quat_to_mat(q_u), quat_to_mat(q_v))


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
