"""Host-independent numerics: what the control path computes with, the same bits on every
x86-64 host with AVX2 and FMA (x86-64-v3).

Two things in numpy pick their code by the host CPU at run time, and so give other last
bits on other hosts, which an MPPI episode (a chaotic loop) turns into another episode:
numpy's float64 ``exp``, ``log``, ``power``, ``arctan2`` and others take AVX-512 paths
(SVML-derived) where the CPU has AVX-512 and glibc's libm elsewhere; and every matrix
product (``@``, ``np.dot``, a 1-D ``np.linalg.norm``, ``np.linalg.solve``) goes to
OpenBLAS, whose kernels (Haswell, SkylakeX, SapphireRapids, ...) sum in other orders.
The control path therefore takes transcendental functions from glibc's libm (through
numba, which calls it without contracting or reordering: ``math.exp`` to the bit) and
sums products in a fixed order with numpy's elementwise arithmetic (exact IEEE
operations, whatever the vector width) and its fixed-order reductions. glibc's libm
picks its FMA variants on every x86-64-v3 host, so results there agree; a host without
FMA would differ in about one result in a thousand (as MuJoCo's own libm calls would).

docs/architecture.md ("Numerics") has how this was found and the settings that check it.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numba
import numpy as np

from .types import Array

__all__ = ["dot", "exp", "log", "norm", "solve_exact", "spline_product", "weighted_rows"]


@numba.vectorize(["float64(float64)"], cache=True)
def _exp(x: float) -> float:  # pragma: no cover - compiled
    return math.exp(x)


@numba.vectorize(["float64(float64)"], cache=True)
def _log(x: float) -> float:  # pragma: no cover - compiled
    return math.log(x)


def exp(x: Array | float) -> Array:
    """e^x elementwise (any shape), glibc's ``exp`` to the bit."""
    return np.asarray(_exp(np.asarray(x, dtype=np.float64)))


def log(x: Array | float) -> Array:
    """ln x elementwise (any shape), glibc's ``log`` to the bit (-inf at 0, nan below)."""
    return np.asarray(_log(np.asarray(x, dtype=np.float64)))


def dot(a: Array, b: Array) -> Array:
    """sum over the last axis of ``a * b`` (broadcast), in numpy's fixed order: ``m @ v``
    for m (..., n) and v (n,), a 1-D dot product, or ``a @ a.T`` as
    ``dot(a[:, None], a[None])``."""
    return np.asarray((np.asarray(a) * np.asarray(b)).sum(axis=-1))


def weighted_rows(w: Array, rows: Array) -> Array:
    """sum_k w_k rows_k: w (K,), rows (K, ...) -> (...), added in order k (numpy reduces
    a leading axis row by row, an elementwise add per row)."""
    rows = np.asarray(rows)
    flat = rows.reshape(rows.shape[0], -1)
    return np.asarray((np.asarray(w)[:, None] * flat).sum(axis=0).reshape(rows.shape[1:]))


_F2 = numba.float64[:, :]
_F3 = numba.float64[:, :, :]


# signatures given, so that they compile (or load from the cache) at import, not at the
# first iteration
@numba.njit(numba.void(_F2, _F3, _F3), cache=True, nogil=True)
def _spline_product(basis: Array, knots: Array, out: Array) -> None:  # pragma: no cover
    for k in range(knots.shape[0]):
        for t in range(basis.shape[0]):
            for d in range(knots.shape[2]):
                acc = basis[t, 0] * knots[k, 0, d]
                for j in range(1, basis.shape[1]):
                    acc += basis[t, j] * knots[k, j, d]
                out[k, t, d] = acc


def spline_product(basis: Array, knots: Array) -> Array:
    """``basis @ knots`` batched: basis (T, n), knots (K, n, d) -> (K, T, d), summed over
    n in order (n is a handful of spline knots); compiled, 10 times numpy's matmul's speed
    for the sampler's shapes."""
    basis = np.ascontiguousarray(basis, dtype=np.float64)
    knots = np.ascontiguousarray(knots, dtype=np.float64)
    out = np.empty((knots.shape[0], basis.shape[0], knots.shape[2]))
    _spline_product(basis, knots, out)
    return out


def norm(v: Array) -> float:
    """The Euclidean length of a vector (n,), its squares summed in order."""
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    return math.sqrt(float((v * v).sum()))


def solve_exact(a: Array, b: Array) -> Array:
    """x with a x = b for a small non-singular a (n, n) and b (n, m): solved in exact
    rational arithmetic (the floats are exact rationals), rounded once, so the same on
    every host; for set-up work (n of a few tens at most), never per iteration."""
    n = a.shape[0]
    if a.shape != (n, n) or b.ndim != 2 or b.shape[0] != n:
        raise ValueError(f"a must be (n, n) and b (n, m), got {a.shape} and {b.shape}")
    rows = [[Fraction(float(v)) for v in (*a[i], *b[i])] for i in range(n)]
    for col in range(n):
        pivot = next((r for r in range(col, n) if rows[r][col] != 0), None)
        if pivot is None:
            raise ValueError("singular matrix")
        rows[col], rows[pivot] = rows[pivot], rows[col]
        top = rows[col]
        top[:] = [v / top[col] for v in top]
        for r in range(n):
            if r != col and rows[r][col] != 0:
                f = rows[r][col]
                rows[r] = [v - f * p for v, p in zip(rows[r], top, strict=True)]
    return np.array([[float(v) for v in row[n:]] for row in rows])
