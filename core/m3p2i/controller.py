"""Multi-Modal MPPI (paper Sec. IV-C, Alg. 3), free of physics and transport.

The controller owns the sampling distributions and the update rules; an
``Evaluator`` (the rollout backend with the scenario's costs, local or on a
worker pool) turns control samples into step costs.

Per iteration, for N alternatives of K samples each (K_i where an alternative
asks for its own count):
  V_k = clip(mu_i + s_i eps_k), the last sample of each alternative noise-free
  (s_i the alternative's noise scale, 1 unless it asks otherwise);
  S_i(V_k) = sum_t gamma^t C_i(x_{t,k}, v_{t,k})                     (eq. 8)
  w_i, beta_i from Alg. 2; mu_i = sum_k w_i(V_k) V_k                    (eq. 9-12)
  w~ over all N K samples; u = (1 - alpha_u) u + alpha_u sum_k w~_k V_k (eq. 13-14)
then u_0 is the command and u and every mu_i are shifted back one step: the warm start of
an iteration one control period later. When the next iteration plans from a State more
or less than one period later (a realtime controller that overran its period, or one
that iterates on every new State), :meth:`M3P2I.plan_from` shifts them by the periods
that passed instead (:meth:`M3P2I.advance`), fractional steps interpolated. With N = 1
this is classic MPPI with Halton-spline noise.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from ..numerics import dot, weighted_rows
from .config import ControllerConfig
from .sampler import HaltonSplineSampler
from .temperature import WeightResult, importance_weights

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Alternative:
    """One plan alternative as the controller sees it.

    key: identity across iterations (its mean and temperature are kept by key);
    u_min / u_max: optional per-alternative control bounds (nu,), inside the
    controller's bounds (e.g. the push skill fixes the suction channel to 0);
    noise_scale: the alternative's sampling noise as a multiple of the
    sampler's sigma (> 0; below 1 for fine corrections, above 1 for wide moves);
    samples: its number of samples (None: the config's samples_per_alternative;
    at least the upper end of the effective-sample band).
    """

    key: str
    u_min: tuple[float, ...] | None = None
    u_max: tuple[float, ...] | None = None
    noise_scale: float = 1.0
    samples: int | None = None

    def __post_init__(self) -> None:
        if not (self.noise_scale > 0 and np.isfinite(self.noise_scale)):
            raise ValueError(f"alternative {self.key!r}: noise_scale must be > 0")
        if self.samples is not None and self.samples < 2:
            raise ValueError(f"alternative {self.key!r}: samples must be >= 2")


@dataclass(frozen=True)
class Group:
    """Samples [start, stop) of the batch belong to alternative ``key``."""

    key: str
    start: int
    stop: int


@dataclass
class Evaluation:
    """costs: (M, T) running costs per sample and step (+inf where diverged);
    rollout_s / cost_s: seconds spent simulating and evaluating costs."""

    costs: Array
    rollout_s: float = 0.0
    cost_s: float = 0.0


class Evaluator(Protocol):
    """controls (M, T, nu) and their alternative groups -> step costs (M, T)."""

    def __call__(self, controls: Array, groups: Sequence[Group]) -> Evaluation: ...


@dataclass
class AlternativeReport:
    """Per-alternative figures of one iteration."""

    key: str
    weight_share: float
    best_cost: float
    eta: float
    beta: float


@dataclass
class IterationReport:
    """What one iteration did: shares, costs, temperatures and timings (ms)."""

    alternatives: list[AlternativeReport]
    eta: float
    beta: float
    sampling_ms: float
    rollout_ms: float
    cost_ms: float
    update_ms: float
    total_ms: float
    diverged: int

    @property
    def shares(self) -> dict[str, float]:
        return {a.key: a.weight_share for a in self.alternatives}


@dataclass
class StepResult:
    """command: (nu,) control to apply now; plan: (T, nu) the blended mean
    before the back-shift; report: the iteration's figures."""

    command: Array
    plan: Array
    report: IterationReport
    extra: dict[str, float] = field(default_factory=dict)


def _shift(seq: Array) -> Array:
    """Back-shift a (T, nu) sequence by one step, repeating the last entry."""
    out = np.empty_like(seq)
    out[:-1] = seq[1:]
    out[-1] = seq[-1]
    return out


#: Shifts this close to a whole number of steps are that number (sim times are sums of
#: timesteps, so one control period of a lock-step episode is 1 +- 1e-12 periods).
WHOLE_STEP_TOLERANCE = 1e-6


def shift_by(seq: Array, steps: float) -> Array:
    """Back-shift a (T, nu) sequence by ``steps`` >= 0 (fractional: linear between the two
    rows around it), repeating the last entry past the end. A whole number of steps
    copies rows exactly (``shift_by(s, 1)`` is :func:`_shift`'s, to the bit)."""
    if not steps >= 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    T = len(seq)
    whole = round(steps)
    if abs(steps - whole) <= WHOLE_STEP_TOLERANCE:
        return seq[np.minimum(np.arange(T) + whole, T - 1)].copy()
    n = int(np.floor(steps))
    frac = steps - n
    lo = seq[np.minimum(np.arange(T) + n, T - 1)]
    hi = seq[np.minimum(np.arange(T) + n + 1, T - 1)]
    return (1.0 - frac) * lo + frac * hi


class M3P2I:
    """The multi-modal MPPI controller; see the module docstring for the method."""

    def __init__(self, cfg: ControllerConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.T = cfg.horizon
        self.nu = cfg.nu
        self.u_min = np.asarray(cfg.u_min, dtype=np.float64)
        self.u_max = np.asarray(cfg.u_max, dtype=np.float64)
        self.discount = cfg.gamma ** np.arange(self.T, dtype=np.float64)
        self.sampler = HaltonSplineSampler(cfg.sampler, self.T, self.nu, seed=seed)
        self.reset()

    def reset(self) -> None:
        """Forget all means and temperatures (start of an episode)."""
        self.u: Array = np.zeros((self.T, self.nu))
        self.means: dict[str, Array] = {}
        self.betas: dict[str, float] = {}
        self.beta_blend = self.cfg.beta_init
        self._ready: Array | None = None  # noise drawn ahead by prepare()
        # the last plan and means before their back-shift, and the sim time (s) they are
        # of when the caller said it (plan_from); None before the first iteration
        self._unshifted: tuple[Array, dict[str, Array], float | None] | None = None
        self._plan_time: float | None = None  # the sim time the next iteration plans from

    def warm_from(self, other: M3P2I) -> None:
        """Go on from ``other``'s means, temperatures and last plan (a controller of the
        same horizon and controls, made for a new configuration)."""
        if (other.T, other.nu) != (self.T, self.nu):
            raise ValueError(f"horizon and controls {(other.T, other.nu)} != {(self.T, self.nu)}")
        self.u = other.u.copy()
        self.means = dict(other.means)
        self.betas = dict(other.betas)
        self.beta_blend = other.beta_blend
        self._unshifted = other._unshifted

    def plan_from(self, sim_time: float, period: float) -> None:
        """The next iteration plans from sim time ``sim_time`` (s), its iterations meant to
        be ``period`` s apart: u and every mean move by the periods since the sim time of
        the last iteration's plan (:meth:`advance`; not before the first, nor when that
        one's time was not said), and the next plan is of ``sim_time``."""
        self._plan_time = sim_time
        if self._unshifted is not None and (last := self._unshifted[2]) is not None:
            self.advance(max(sim_time - last, 0.0) / period)

    def advance(self, steps: float) -> None:
        """The next iteration plans from ``steps`` control periods after the last one (its
        State's sim time minus the last's, over the period): u and every mean become the
        last iteration's shifted back by ``steps`` (:func:`shift_by`) instead of the one
        step :meth:`update` assumed. ``advance(1)`` changes nothing; before the first
        iteration nothing is shifted."""
        if self._unshifted is None:
            return
        plan, means, _ = self._unshifted
        if abs(steps - 1.0) <= WHOLE_STEP_TOLERANCE:
            return  # update's own shift
        self.u = shift_by(plan, steps)
        self.means = {key: shift_by(mean, steps) for key, mean in means.items()}

    def prepare(self, alternatives: Sequence[Alternative]) -> None:
        """Draw the next iteration's noise now, for ``alternatives``' sample counts: a
        caller that waits between iterations (a realtime controller, for its next State)
        takes the draw off the way from the State to the command. The next
        :meth:`sample` uses it if its alternatives take as many samples, else draws
        again (the stream then skips the points drawn here)."""
        self._ready = self.sampler.sample(sum(self.samples_of(a) for a in alternatives))

    def _bounds(self, alt: Alternative) -> tuple[Array, Array]:
        lo = self.u_min if alt.u_min is None else np.maximum(self.u_min, alt.u_min)
        hi = self.u_max if alt.u_max is None else np.minimum(self.u_max, alt.u_max)
        if lo.shape != (self.nu,) or hi.shape != (self.nu,) or np.any(lo > hi):
            raise ValueError(f"alternative {alt.key!r}: bounds must be (nu,) with u_min <= u_max")
        return lo, hi

    def _weights(self, costs: Array, beta: float) -> WeightResult:
        c = self.cfg
        return importance_weights(
            costs,
            beta,
            c.eta_bounds,
            beta_down=c.beta_down,
            beta_up=c.beta_up,
            beta_limits=c.beta_limits,
            max_steps=c.max_temperature_steps,
        )

    def sample(self, alternatives: Sequence[Alternative]) -> tuple[Array, list[Group]]:
        """Controls (N K, T, nu) around each alternative's mean, and their groups.

        Alternatives seen for the first time start from the blended mean;
        alternatives no longer listed are forgotten.
        """
        if not alternatives:
            raise ValueError("at least one alternative is needed")
        keys = [a.key for a in alternatives]
        if len(set(keys)) != len(keys):
            raise ValueError(f"alternative keys must be unique, got {keys}")
        for key in list(self.means):
            if key not in keys:
                del self.means[key]
                del self.betas[key]
        counts = [self.samples_of(a) for a in alternatives]
        ready, self._ready = self._ready, None
        eps = ready if ready is not None and len(ready) == sum(counts) else None
        if eps is None:
            eps = self.sampler.sample(sum(counts))
        controls = np.empty_like(eps)
        groups: list[Group] = []
        start = 0
        for alt, k in zip(alternatives, counts, strict=True):
            if alt.key not in self.means:
                self.means[alt.key] = self.u.copy()
                self.betas[alt.key] = self.cfg.beta_init
            block = controls[start : start + k]
            lo, hi = self._bounds(alt)
            noise = eps[start : start + k]
            if alt.noise_scale != 1.0:
                noise *= alt.noise_scale
            np.add(noise, self.means[alt.key], out=block)
            block[-1] = self.means[alt.key]
            np.clip(block, lo, hi, out=block)
            groups.append(Group(alt.key, start, start + k))
            start += k
        return controls, groups

    def samples_of(self, alt: Alternative) -> int:
        """The number of samples ``alt`` gets (its own count or samples_per_alternative);
        ValueError if it asks for fewer than the effective-sample band's upper end."""
        if alt.samples is None:
            return self.cfg.samples_per_alternative
        return self.cfg.check_samples(alt.samples, f"alternative {alt.key!r}")

    def update(self, controls: Array, groups: Sequence[Group], step_costs: Array) -> StepResult:
        """Weights, means and the blended command from the evaluated samples.

        controls: (M, T, nu); step_costs: (M, T). Returns the command u_0 and
        shifts every mean back one step (warm start).
        """
        t0 = time.perf_counter()
        step_costs = np.where(np.isfinite(step_costs), step_costs, np.inf)
        total = dot(step_costs, self.discount)
        reports: list[AlternativeReport] = []
        for g in groups:
            res = self._weights(total[g.start : g.stop], self.betas[g.key])
            self.betas[g.key] = res.beta
            if res.finite:
                self.means[g.key] = weighted_rows(res.weights, controls[g.start : g.stop])
            reports.append(AlternativeReport(g.key, 0.0, res.rho, res.eta, res.beta))
        blend = self._weights(total, self.beta_blend)
        self.beta_blend = blend.beta
        if blend.finite:
            target = weighted_rows(blend.weights, controls)
            a = self.cfg.alpha_u
            self.u = (1.0 - a) * self.u + a * target
            for rep, g in zip(reports, groups, strict=True):
                rep.weight_share = float(blend.weights[g.start : g.stop].sum())
        plan = np.clip(self.u, self.u_min, self.u_max)
        command = plan[0].copy()
        self._unshifted = (plan, dict(self.means), self._plan_time)
        self.u = _shift(plan)
        for key in self.means:
            self.means[key] = _shift(self.means[key])
        update_ms = (time.perf_counter() - t0) * 1e3
        report = IterationReport(
            alternatives=reports,
            eta=blend.eta,
            beta=blend.beta,
            sampling_ms=0.0,
            rollout_ms=0.0,
            cost_ms=0.0,
            update_ms=update_ms,
            total_ms=update_ms,
            diverged=int((~np.isfinite(total)).sum()),
        )
        return StepResult(command=command, plan=plan, report=report)

    def step(self, alternatives: Sequence[Alternative], evaluate: Evaluator) -> StepResult:
        """One full iteration: sample, evaluate, update; timings in the report."""
        t0 = time.perf_counter()
        controls, groups = self.sample(alternatives)
        t1 = time.perf_counter()
        ev = evaluate(controls, groups)
        if ev.costs.shape != controls.shape[:2]:
            raise ValueError(
                f"evaluator returned costs {ev.costs.shape}, expected {controls.shape[:2]}"
            )
        result = self.update(controls, groups, ev.costs)
        t3 = time.perf_counter()
        r = result.report
        r.sampling_ms = (t1 - t0) * 1e3
        r.rollout_ms = ev.rollout_s * 1e3
        r.cost_ms = ev.cost_s * 1e3
        r.total_ms = (t3 - t0) * 1e3
        return result
