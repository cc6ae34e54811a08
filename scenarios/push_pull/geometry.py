"""Orientation metric and small vector helpers for the push-pull costs."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def phi_axes(u: Array, v: Array) -> Array:
    """The paper's symmetric orientation error between two frames.

    u, v: (..., 3, 3) rotation matrices whose columns are the frames' axes.
    phi = min_{i,j} (2 - |u_1 . v_i| - |u_2 . v_j|), in [0, 2]; 0 when two axes
    of the object coincide (up to sign) with axes of the goal.
    """
    dots = np.abs(np.einsum("...ai,...aj->...ij", u, v))  # (..., 3, 3): |u_i . v_j|
    best1 = dots[..., 0, :].max(axis=-1)
    best2 = dots[..., 1, :].max(axis=-1)
    out: Array = 2.0 - best1 - best2
    return out


def phi_planar(yaw: Array | float, goal_yaw: float = 0.0) -> Array:
    """phi for frames rotated about z only: 2 - 2 max(|cos d|, |sin d|), d = yaw - goal_yaw."""
    d = np.asarray(yaw, dtype=np.float64) - goal_yaw
    out: Array = 2.0 - 2.0 * np.maximum(np.abs(np.cos(d)), np.abs(np.sin(d)))
    return out


def quat_to_mat(q: Array) -> Array:
    """Unit quaternions (..., 4) as (w, x, y, z) -> rotation matrices (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    out = np.empty(w.shape + (3, 3))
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


def yaw_mat(yaw: float) -> Array:
    """Rotation about z by ``yaw`` radians: (3, 3)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
