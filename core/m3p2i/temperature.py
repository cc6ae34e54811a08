"""Importance weights with the temperature kept in an eta band (paper Alg. 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..numerics import exp

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class WeightResult:
    """weights: (K,) summing to 1 over the finite costs (zeros if none is finite);
    rho: min cost; eta: normaliser (effective sample count); beta: temperature
    after the update; steps: Alg. 2 iterations used; finite: any finite cost."""

    weights: Array
    rho: float
    eta: float
    beta: float
    steps: int
    finite: bool


def importance_weights(
    costs: Array,
    beta: float,
    eta_bounds: tuple[float, float],
    *,
    beta_down: float = 0.9,
    beta_up: float = 1.2,
    beta_limits: tuple[float, float] = (1e-6, 1e6),
    max_steps: int = 200,
) -> WeightResult:
    """Weights w_k = exp(-(S_k - rho) / beta) / eta, with beta adapted in the loop.

    costs: (K,) total costs S_k (+inf for diverged samples). While eta lies
    outside [eta_l, eta_u], beta is multiplied by ``beta_down`` (eta too high)
    or ``beta_up`` (too low) and eta recomputed, as in Alg. 2. The loop is
    bounded by ``max_steps`` and by ``beta_limits``: with all costs equal eta
    equals K for every beta and no beta can satisfy the band.
    """
    costs = np.asarray(costs, dtype=np.float64)
    finite = np.isfinite(costs)
    if not finite.any():
        return WeightResult(np.zeros_like(costs), float("inf"), 0.0, beta, 0, False)
    rho = float(costs[finite].min())
    shifted = np.where(finite, costs - rho, np.inf)
    lo, hi = eta_bounds
    b_lo, b_hi = beta_limits
    steps = 0
    while True:
        expo = exp(-shifted / beta)
        eta = float(expo.sum())
        if lo <= eta <= hi or steps >= max_steps:
            break
        new_beta = beta * (beta_down if eta > hi else beta_up)
        new_beta = min(max(new_beta, b_lo), b_hi)
        if new_beta == beta:
            break
        beta = new_beta
        steps += 1
    return WeightResult(expo / eta, rho, eta, beta, steps, True)
