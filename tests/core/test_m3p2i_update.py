"""M3P2I's update and sampling (paper eq. 8-14, Alg. 3) against a hand computation.

The controller is fed its own samples and made-up costs through ``update``;
every number it keeps (each alternative's mean and beta, the blended mean u,
the command) is recomputed here from the paper's equations with ``alg2``, the
plain Alg. 2 of test_m3p2i_temperature.py (repeated below: tests/core is no
package).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from m3p2i_aip.core.m3p2i import controller as controller_module
from m3p2i_aip.core.m3p2i.config import ControllerConfig, SamplerConfig
from m3p2i_aip.core.m3p2i.controller import (
    M3P2I,
    Alternative,
    Evaluation,
    Group,
    IterationReport,
    StepResult,
)
from m3p2i_aip.core.m3p2i.sampler import HaltonSplineSampler


def alg2(costs, beta, bounds, down, up, limits=(1e-6, 1e6), max_steps=200):
    """Alg. 2 and eq. 9-11: (weights, rho, eta, beta)."""
    s = np.asarray(costs, dtype=np.float64)
    fin = np.isfinite(s)
    rho = float(s[fin].min())
    lo, hi = bounds
    steps = 0
    while True:
        e = np.zeros_like(s)
        e[fin] = np.exp(-(s[fin] - rho) / beta)
        eta = float(e.sum())
        if lo <= eta <= hi or steps >= max_steps:
            break
        new = min(max(beta * (down if eta > hi else up), limits[0]), limits[1])
        if new == beta:
            break
        beta, steps = new, steps + 1
    return e / eta, rho, eta, beta


def back_shift(seq):
    """BackShift of Alg. 3: one step earlier, the last entry repeated."""
    return np.concatenate([seq[1:], seq[-1:]])


T, NU = 6, 2
BOUNDS = (2.0, 5.0)


def config(**kw):
    base = dict(
        samples_per_alternative=20,
        horizon=T,
        gamma=0.9,
        alpha_u=0.6,
        eta_bounds=BOUNDS,
        beta_init=0.7,
        beta_down=0.8,
        beta_up=1.3,
        u_min=[-2.0, -1.0],
        u_max=[2.0, 1.5],
        sampler=SamplerConfig(sigma=[1.0, 0.5], knot_every=2),
    )
    base.update(kw)
    return ControllerConfig(**base)


class Expected:
    """The controller's state recomputed from the paper, one update at a time."""

    def __init__(self, cfg, keys, u):
        self.cfg = cfg
        self.u = u.copy()
        self.betas = {k: cfg.beta_init for k in keys}
        self.beta_blend = cfg.beta_init
        self.discount = cfg.gamma ** np.arange(cfg.horizon)

    def update(self, controls, groups, costs):
        c = self.cfg
        total = np.where(np.isfinite(costs), costs, np.inf) @ self.discount  # eq. 8
        means, reports = {}, {}
        for g in groups:
            w, rho, eta, beta = alg2(
                total[g.start : g.stop], self.betas[g.key], c.eta_bounds, c.beta_down, c.beta_up
            )
            self.betas[g.key] = beta  # beta_i is kept per alternative
            means[g.key] = np.einsum("k,ktu->tu", w, controls[g.start : g.stop])  # eq. 12
            reports[g.key] = (rho, eta, beta)
        w, _, eta, beta = alg2(total, self.beta_blend, c.eta_bounds, c.beta_down, c.beta_up)
        self.beta_blend = beta  # eq. 13 with its own band, over all N K samples
        target = np.einsum("k,ktu->tu", w, controls)
        u = (1 - c.alpha_u) * self.u + c.alpha_u * target  # eq. 14
        plan = np.clip(u, c.u_min, c.u_max)
        self.u = back_shift(plan)
        shares = {g.key: w[g.start : g.stop].sum() for g in groups}
        return plan, {k: back_shift(m) for k, m in means.items()}, reports, (eta, beta), shares


def made_up_costs(rng, groups, scales):
    costs = np.empty((groups[-1].stop, T))
    for g in groups:
        costs[g.start : g.stop] = scales[g.key] * rng.uniform(0.0, 1.0, (g.stop - g.start, T))
    return costs


def test_update_is_eq_8_to_14_over_two_iterations():
    """Per-alternative weights and means with each alternative's own beta carried from the
    last iteration, the blend over all samples with its own beta, eq. 14 with
    alpha_u = 0.6 from a non-zero u, the command u_0, then u and every mean back-shifted."""
    cfg = config()
    alts = [Alternative("a"), Alternative("b"), Alternative("c", noise_scale=2.0)]
    scales = {"a": 1.0, "b": 30.0, "c": 300.0}
    rng = np.random.default_rng(7)
    c = M3P2I(cfg, seed=3)
    c.u = rng.uniform(-1.0, 1.0, (T, NU))
    exp = Expected(cfg, [a.key for a in alts], c.u)
    for it in range(3):
        controls, groups = c.sample(alts)
        costs = made_up_costs(rng, groups, scales)
        costs[0, 2] = np.nan  # a diverged sample: no weight, counted
        costs[25, 0] = np.inf
        starting = dict(c.betas)
        plan, means, reports, (eta, beta), shares = exp.update(controls, groups, costs)
        res = c.update(controls, groups, costs)
        np.testing.assert_allclose(res.plan, plan, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(res.command, res.plan[0])
        np.testing.assert_allclose(c.u, exp.u, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(c.u, back_shift(res.plan))
        for key, mean in means.items():
            np.testing.assert_allclose(c.means[key], mean, rtol=1e-12, atol=1e-12)
            assert c.betas[key] == pytest.approx(exp.betas[key], rel=1e-12)
        assert c.beta_blend == pytest.approx(exp.beta_blend, rel=1e-12)
        r = res.report
        assert [a.key for a in r.alternatives] == ["a", "b", "c"]
        for a in r.alternatives:
            rho, eta_i, beta_i = reports[a.key]
            assert (a.best_cost, a.eta, a.beta) == pytest.approx((rho, eta_i, beta_i), rel=1e-12)
            assert a.weight_share == pytest.approx(shares[a.key], rel=1e-9, abs=1e-300)
            assert BOUNDS[0] <= a.eta <= BOUNDS[1]
        assert (r.eta, r.beta) == pytest.approx((eta, beta), rel=1e-12)
        assert r.diverged == 2
        assert sum(r.shares.values()) == pytest.approx(1.0)
        if it > 0:
            # the carried betas matter: from beta_init, Alg. 2 would end elsewhere
            differ = []
            for g in groups:
                assert starting[g.key] != cfg.beta_init
                total = costs[g.start : g.stop] @ exp.discount
                fresh = alg2(total, cfg.beta_init, BOUNDS, cfg.beta_down, cfg.beta_up)[3]
                differ.append(fresh != pytest.approx(c.betas[g.key], rel=1e-6))
            assert any(differ)
    # the betas differ by alternative (costs of different scales): one per alternative
    assert len({round(b, 9) for b in c.betas.values()}) == 3


def test_eq14_with_alpha_below_one_by_hand():
    """Two samples, one alternative: u = (1 - a) u_prev + a sum_k w_k v_k (eq. 14)."""
    cfg = config(samples_per_alternative=2, eta_bounds=(1.0, 2.0), alpha_u=0.25, beta_init=1.0)
    c = M3P2I(cfg, seed=0)
    c.sample([Alternative("a")])
    u_prev = np.tile([[0.8, -0.4]], (T, 1))
    c.u = u_prev.copy()
    controls = np.stack([np.full((T, NU), 1.0), np.full((T, NU), -1.0)])
    costs = np.zeros((2, T))
    costs[1, 0] = np.log(3.0)  # S = [0, ln 3]: eta = 1 + 1/3 inside [1, 2], w = [3/4, 1/4]
    res = c.update(controls, [Group("a", 0, 2)], costs)
    target = 0.75 * 1.0 + 0.25 * -1.0  # 0.5 in both dimensions
    expected = 0.75 * u_prev + 0.25 * target  # [[0.725, -0.175]] per step
    np.testing.assert_allclose(res.plan, expected, rtol=1e-14)
    np.testing.assert_allclose(res.command, [0.725, -0.175], rtol=1e-14)
    np.testing.assert_allclose(c.means["a"], np.full((T, NU), 0.5), rtol=1e-14)
    assert res.report.eta == pytest.approx(4 / 3) and res.report.beta == 1.0
    assert res.report.alternatives[0].weight_share == pytest.approx(1.0)


def test_the_command_is_clipped_and_u_and_every_mean_shift_back_one_step():
    cfg = config(samples_per_alternative=2, eta_bounds=(1.0, 2.0), alpha_u=1.0)
    c = M3P2I(cfg, seed=0)
    c.sample([Alternative("a"), Alternative("b")])
    ramp = np.arange(T, dtype=np.float64)[:, None] * np.array([1.0, -0.5])  # beyond the bounds
    controls = np.stack([ramp, ramp, -ramp, -ramp])
    costs = np.zeros((4, T))
    costs[2:] = 1e6  # b's samples take no blended weight
    res = c.update(controls, [Group("a", 0, 2), Group("b", 2, 4)], costs)
    plan = np.clip(ramp, cfg.u_min, cfg.u_max)
    np.testing.assert_array_equal(res.plan, plan)
    np.testing.assert_array_equal(res.command, plan[0])
    np.testing.assert_array_equal(c.u, np.vstack([plan[1:], plan[-1:]]))
    # the means are weighted means of unclipped samples, shifted, not clipped
    np.testing.assert_allclose(c.means["a"], np.vstack([ramp[1:], ramp[-1:]]))
    np.testing.assert_allclose(c.means["b"], -np.vstack([ramp[1:], ramp[-1:]]))
    assert res.report.alternatives[1].weight_share == 0.0


def test_the_blend_keeps_its_own_band_not_n_times_it():
    """eq. 13: eta of the blend over N K samples stays in [eta_l, eta_u] itself."""
    cfg = config(samples_per_alternative=50, eta_bounds=(3.0, 10.0), beta_init=100.0)
    alts = [Alternative(k) for k in "abcd"]
    c = M3P2I(cfg, seed=1)
    rng = np.random.default_rng(0)
    for _ in range(3):
        controls, groups = c.sample(alts)
        costs = rng.uniform(0.0, 1.0, (200, T))
        total = costs @ (cfg.gamma ** np.arange(T))
        expected = alg2(total, c.beta_blend, (3.0, 10.0), cfg.beta_down, cfg.beta_up)
        res = c.update(controls, groups, costs)
        assert 3.0 <= res.report.eta <= 10.0
        assert (res.report.eta, res.report.beta) == pytest.approx(expected[2:], rel=1e-12)


@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(1e-2, 1e3), n=st.integers(1, 4))
@settings(max_examples=25)
def test_blend_eta_in_band_and_a_constant_cost_changes_nothing(seed, scale, n):
    """For random costs the blend's eta ends in its band wherever a beta within the limits
    reaches it; adding a constant to every step cost of every sample leaves the plan, the
    means and the betas as they were, up to the rounding of the shifted totals.

    Two things bound the properties, both found by examples: with more than eta_u
    samples tied at the least cost, eta is at least their count for every beta (the band
    is out of reach); and the shift's rounding, one ulp of the shifted totals, is divided
    by beta in the weights, so the plan may move by ulp / beta times the controls."""
    cfg = config(samples_per_alternative=40, eta_bounds=(3.0, 10.0))
    alts = [Alternative(str(i)) for i in range(n)]
    rng = np.random.default_rng(seed)
    a, b = M3P2I(cfg, seed=2), M3P2I(cfg, seed=2)
    controls, groups = a.sample(alts)
    b.sample(alts)
    costs = np.round(scale * rng.uniform(0.0, 1.0, (40 * n, T)) * 64) / 64
    ra = a.update(controls, groups, costs)
    rb = b.update(controls, groups, costs + 1024.0)
    total = costs @ a.discount
    floor = float(np.exp(-(total - total.min()) / cfg.beta_limits[0]).sum())
    if floor <= 10.0:
        assert 3.0 <= ra.report.eta <= 10.0
    else:  # the band is out of reach: beta goes to its lower limit
        assert ra.report.eta == pytest.approx(floor) and a.beta_blend == cfg.beta_limits[0]
    ulps = 4 * np.spacing((costs + 1024.0).sum(axis=1).max())
    betas = [a.beta_blend, *a.betas.values()]
    atol = ulps / min(betas) * np.abs(controls).max() + 1e-15
    np.testing.assert_allclose(rb.plan, ra.plan, rtol=0, atol=atol)
    for k in a.means:
        np.testing.assert_allclose(b.means[k], a.means[k], rtol=0, atol=atol)
        assert b.betas[k] == pytest.approx(a.betas[k], rel=1e-9)
    assert b.beta_blend == pytest.approx(a.beta_blend, rel=1e-9)


def test_sampling_by_hand():
    """V_k = clip(mu_i + s_i eps_k) in the alternative's bounds, the last sample of each
    alternative noise-free; new alternatives start from u."""
    cfg = config(samples_per_alternative=6)
    c = M3P2I(cfg, seed=11)
    eps = HaltonSplineSampler(cfg.sampler, T, NU, seed=11).sample(6 + 5 + 6)
    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, (T, NU))
    c.u = u.copy()
    alts = [
        Alternative("wide", noise_scale=2.0),
        Alternative("own", samples=5, u_min=(-0.5, -5.0), u_max=(5.0, 0.25)),
        Alternative("plain"),
    ]
    controls, groups = c.sample(alts)
    assert groups == [Group("wide", 0, 6), Group("own", 6, 11), Group("plain", 11, 17)]
    assert controls.shape == (17, T, NU)
    lo, hi = np.array(cfg.u_min), np.array(cfg.u_max)
    np.testing.assert_allclose(controls[:5], np.clip(u + 2.0 * eps[:5], lo, hi), rtol=1e-14)
    own_lo, own_hi = np.maximum(lo, [-0.5, -5.0]), np.minimum(hi, [5.0, 0.25])
    np.testing.assert_allclose(controls[6:10], np.clip(u + eps[6:10], own_lo, own_hi), rtol=1e-14)
    np.testing.assert_allclose(controls[11:16], np.clip(u + eps[11:16], lo, hi), rtol=1e-14)
    for g, (a, b) in zip(groups, [(lo, hi), (own_lo, own_hi), (lo, hi)], strict=True):
        np.testing.assert_array_equal(controls[g.stop - 1], np.clip(u, a, b))  # noise-free
    # new alternatives start from u with beta_init; the means are not clipped copies
    for key in ("wide", "own", "plain"):
        np.testing.assert_array_equal(c.means[key], u)
        assert c.betas[key] == cfg.beta_init
    # the next draw continues the stream; a dropped alternative is forgotten with its beta
    c.betas["own"] = 42.0
    controls2, groups2 = c.sample([Alternative("own", samples=5)])
    assert set(c.means) == {"own"} and set(c.betas) == {"own"}
    assert c.betas["own"] == 42.0
    eps2 = HaltonSplineSampler(cfg.sampler, T, NU, seed=11)
    eps2.sample(17)
    np.testing.assert_allclose(controls2[:4], np.clip(u + eps2.sample(5)[:4], lo, hi), rtol=1e-14)


def test_samples_of():
    c = M3P2I(config(samples_per_alternative=9), seed=0)
    assert c.samples_of(Alternative("a")) == 9
    assert c.samples_of(Alternative("a", samples=5)) == 5  # eta_u = 5: allowed
    with pytest.raises(ValueError) as e:
        c.samples_of(Alternative("a", samples=4))
    assert str(e.value) == (
        "alternative 'a': 4 samples, fewer than the effective-sample band's upper end "
        "eta_bounds[1] = 5.0"
    )


def test_alternative_and_sample_errors_name_what_is_wrong():
    c = M3P2I(config(), seed=0)
    with pytest.raises(ValueError) as e:
        c.sample([])
    assert str(e.value) == "at least one alternative is needed"
    with pytest.raises(ValueError) as e:
        c.sample([Alternative("a"), Alternative("a")])
    assert str(e.value) == "alternative keys must be unique, got ['a', 'a']"
    for bad in [
        Alternative("x", u_min=(0.5, 0.0), u_max=(0.0, 1.0)),  # u_min > u_max
        Alternative("x", u_min=(3.0, -1.0)),  # above the controller's u_max = 2
        Alternative("x", u_max=(-3.0, 1.0)),
        Alternative("x", u_min=((0.0, 0.0), (0.0, 0.0))),  # not (nu,)
    ]:
        with pytest.raises(ValueError) as e:
            c.sample([bad])
        assert str(e.value) == "alternative 'x': bounds must be (nu,) with u_min <= u_max"
    c.sample([Alternative("x", u_min=(2.0, 1.5))])  # u_min == u_max: allowed
    with pytest.raises(ValueError) as e:
        Alternative("n", noise_scale=0.0)
    assert str(e.value) == "alternative 'n': noise_scale must be > 0"
    with pytest.raises(ValueError):
        Alternative("n", noise_scale=float("inf"))
    Alternative("n", noise_scale=1e-9)
    with pytest.raises(ValueError) as e:
        Alternative("s", samples=1)
    assert str(e.value) == "alternative 's': samples must be >= 2"
    Alternative("s", samples=2)
    Alternative("s", samples=None)


def test_step_times_each_phase(monkeypatch):
    """step: sampling, rollout and cost times from the evaluator, update, total (ms)."""
    ticks = itertools.count(10)
    monkeypatch.setattr(controller_module.time, "perf_counter", lambda: float(next(ticks)))
    cfg = config()
    c = M3P2I(cfg, seed=0)
    seen = []

    def evaluate(controls, groups):
        seen.append((controls.copy(), list(groups)))
        return Evaluation(((controls - 0.5) ** 2).sum(-1), rollout_s=0.25, cost_s=0.125)

    res = c.step([Alternative("a")], evaluate)
    assert isinstance(res, StepResult) and isinstance(res.report, IterationReport)
    r = res.report
    # perf_counter: 10 before sampling, 11 after it, 12 and 13 around the update, 14 at the end
    assert (r.sampling_ms, r.update_ms, r.total_ms) == (1000.0, 1000.0, 4000.0)
    assert (r.rollout_ms, r.cost_ms) == (250.0, 125.0)
    assert res.extra == {}
    assert seen[0][1] == [Group("a", 0, 20)] and seen[0][0].shape == (20, T, NU)
    # update alone: no sampling, rollout or cost time; its total is its own time
    controls, groups = c.sample([Alternative("a")])
    r = c.update(controls, groups, np.zeros((20, T))).report
    assert (r.sampling_ms, r.rollout_ms, r.cost_ms) == (0.0, 0.0, 0.0)
    assert (r.update_ms, r.total_ms) == (1000.0, 1000.0)


def test_step_refuses_costs_of_the_wrong_shape():
    c = M3P2I(config(), seed=0)
    with pytest.raises(ValueError) as e:
        c.step([Alternative("a")], lambda controls, groups: Evaluation(np.zeros((19, T))))
    assert str(e.value) == f"evaluator returned costs (19, {T}), expected (20, {T})"


def test_an_alternative_with_no_finite_cost_keeps_its_mean_and_beta():
    cfg = config(samples_per_alternative=5)
    c = M3P2I(cfg, seed=0)
    c.u = np.ones((T, NU)) * 0.5
    controls, groups = c.sample([Alternative("a"), Alternative("b")])
    costs = np.zeros((10, T))
    costs[5:] = np.inf
    res = c.update(controls, groups, costs)
    np.testing.assert_array_equal(c.means["b"], np.full((T, NU), 0.5))  # shifted, unchanged
    assert c.betas["b"] == cfg.beta_init
    rb = res.report.alternatives[1]
    assert (rb.eta, rb.best_cost, rb.weight_share) == (0.0, np.inf, 0.0)
    assert res.report.diverged == 5
    # nothing finite at all: u only shifts, the shares stay 0
    c2 = M3P2I(cfg, seed=0)
    u = np.arange(T * NU, dtype=np.float64).reshape(T, NU) / 20
    c2.u = u.copy()
    controls, groups = c2.sample([Alternative("a")])
    res = c2.update(controls, groups, np.full((5, T), np.nan))
    np.testing.assert_array_equal(res.plan, np.clip(u, cfg.u_min, cfg.u_max))
    np.testing.assert_array_equal(c2.u, back_shift(res.plan))
    assert res.report.alternatives[0].weight_share == 0.0
    assert (res.report.eta, res.report.diverged) == (0.0, 5)
    assert c2.beta_blend == cfg.beta_init


def test_reset_forgets_means_betas_and_u():
    cfg = config()
    c = M3P2I(cfg, seed=0)
    c.u[:] = 1.0
    c.beta_blend = 5.0
    c.sample([Alternative("a")])
    c.reset()
    assert c.means == {} and c.betas == {} and c.beta_blend == cfg.beta_init
    np.testing.assert_array_equal(c.u, np.zeros((T, NU)))
    assert (c.T, c.nu) == (T, NU)
    np.testing.assert_array_equal(c.discount, 0.9 ** np.arange(T))
    np.testing.assert_array_equal(c.u_min, [-2.0, -1.0])
    np.testing.assert_array_equal(c.u_max, [2.0, 1.5])
    assert c.u_min.dtype == np.float64


def test_the_controller_passes_its_own_temperature_settings():
    """beta_limits and max_temperature_steps of the config reach Alg. 2 (equal costs:
    no beta reaches the band, the bounds decide where beta stops)."""
    cfg = config(samples_per_alternative=20, beta_limits=(0.5, 10.0), max_temperature_steps=500)
    c = M3P2I(cfg, seed=0)
    controls, groups = c.sample([Alternative("a")])
    c.update(controls, groups, np.ones((20, T)))  # eta = 20 > 5 for every beta
    assert c.betas["a"] == 0.5 and c.beta_blend == 0.5
    cfg = config(samples_per_alternative=20, max_temperature_steps=3)
    c = M3P2I(cfg, seed=0)
    controls, groups = c.sample([Alternative("a")])
    c.update(controls, groups, np.ones((20, T)))
    assert c.betas["a"] == pytest.approx(0.7 * 0.8**3)


def test_the_default_seed_is_0():
    a, b = M3P2I(config(), seed=0), M3P2I(config())
    np.testing.assert_array_equal(a.sample([Alternative("x")])[0], b.sample([Alternative("x")])[0])
