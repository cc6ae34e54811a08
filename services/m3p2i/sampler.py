"""Halton-spline noise for MPPI (paper Sec. IV-C, after STORM).

Halton points in [0, 1) are mapped to standard normals through the inverse
error function, scaled by sigma, placed on spline knots every
``knot_every`` steps and interpolated over the horizon by a B-spline.
The spline is linear in its knot values, so its basis is precomputed once as
a (T, n_knots) matrix and every draw is a matrix product.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.interpolate import make_interp_spline
from scipy.special import erfinv
from scipy.stats import qmc

from .config import SamplerConfig

Array = npt.NDArray[np.float64]


def spline_basis(horizon: int, knot_every: int, degree: int) -> Array:
    """Interpolating B-spline basis: (T, n_knots), row t gives the weights of the knots.

    Knots sit at steps 0, knot_every, 2 knot_every, ... up to the first one at or
    past T - 1; at least degree + 1 knots are used.
    """
    n_knots = max(int(np.ceil((horizon - 1) / knot_every)) + 1, degree + 1)
    knot_t = np.arange(n_knots, dtype=np.float64) * knot_every
    eye = np.eye(n_knots)
    spline = make_interp_spline(knot_t, eye, k=degree, axis=0)
    basis: Array = np.asarray(spline(np.arange(horizon, dtype=np.float64)), dtype=np.float64)
    return basis


class HaltonSplineSampler:
    """Draws smooth noise sequences eps: (K, T, nu), deterministic by seed.

    Successive draws continue one scrambled Halton sequence, so each draw is
    new and the stream is reproducible for a given seed.
    """

    def __init__(self, cfg: SamplerConfig, horizon: int, nu: int, seed: int = 0) -> None:
        self.horizon = horizon
        self.nu = nu
        self.basis = spline_basis(horizon, cfg.knot_every, cfg.degree)
        self.n_knots = self.basis.shape[1]
        sigma = np.asarray(cfg.sigma, dtype=np.float64)
        self.sigma: Array = np.broadcast_to(sigma, (nu,)).copy()
        self._halton = qmc.Halton(d=self.n_knots * nu, scramble=True, seed=seed)

    def sample(self, k: int) -> Array:
        """Return k noise sequences, (k, T, nu), each with std ``sigma`` per dimension."""
        u = self._halton.random(k)
        u = np.clip(u, 1e-9, 1.0 - 1e-9)
        gauss = np.sqrt(2.0) * erfinv(2.0 * u - 1.0)
        knots = gauss.reshape(k, self.n_knots, self.nu) * self.sigma
        out: Array = np.einsum("tn,knu->ktu", self.basis, knots)
        return out
