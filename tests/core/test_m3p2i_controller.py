"""Temperature update (Alg. 2) and the blended update (eq. 12-14)."""

import numpy as np
import pytest
from m3p2i_aip.core.m3p2i.config import ControllerConfig, SamplerConfig
from m3p2i_aip.core.m3p2i.controller import M3P2I, Alternative, Evaluation
from m3p2i_aip.core.m3p2i.temperature import importance_weights
from pydantic import ValidationError


@pytest.mark.parametrize("beta", [1e-3, 1.0, 1e3])
@pytest.mark.parametrize("scale", [1e-2, 1.0, 1e3])
def test_eta_ends_in_bounds(beta, scale):
    costs = np.random.default_rng(0).exponential(scale, 200)
    r = importance_weights(costs, beta, (3.0, 10.0))
    assert 3.0 <= r.eta <= 10.0
    assert r.weights.sum() == pytest.approx(1.0)
    assert r.rho == costs.min()


def test_equal_costs_terminate_and_inf_gets_no_weight():
    r = importance_weights(np.ones(50), 1.0, (3.0, 10.0), max_steps=50)
    assert r.steps <= 50 and r.weights.sum() == pytest.approx(1.0)
    c = np.array([1.0, 2.0, np.inf, 3.0] * 20)
    r = importance_weights(c, 1.0, (3.0, 10.0))
    assert np.all(r.weights[np.isinf(c)] == 0)
    none = importance_weights(np.full(5, np.inf), 1.0, (1.0, 2.0))
    assert not none.finite and none.weights.sum() == 0


def quadratic_evaluator(targets):
    """Cost of alternative key k: |v - targets[k]|^2 per step."""

    def evaluate(controls, groups):
        out = np.empty(controls.shape[:2])
        for g in groups:
            out[g.start : g.stop] = ((controls[g.start : g.stop] - targets[g.key]) ** 2).sum(-1)
        return Evaluation(out)

    return evaluate


def cfg(**kw):
    base = dict(
        samples_per_alternative=64,
        horizon=8,
        u_min=[-3.0],
        u_max=[3.0],
        sampler=SamplerConfig(sigma=[1.0]),
    )
    base.update(kw)
    return ControllerConfig(**base)


def test_single_alternative_is_classic_mppi():
    """N = 1: the blended update over one group equals the per-alternative MPPI mean."""
    c = M3P2I(cfg(alpha_u=1.0), seed=3)
    controls, groups = c.sample([Alternative("a")])
    costs = ((controls - 1.5) ** 2).sum(-1)
    total = costs @ c.discount
    w = importance_weights(total, c.cfg.beta_init, c.cfg.eta_bounds).weights
    expected = np.einsum("k,ktu->tu", w, controls)
    res = c.update(controls, groups, costs)
    np.testing.assert_allclose(res.plan, np.clip(expected, -3, 3))
    np.testing.assert_allclose(c.means["a"], np.vstack([expected[1:], expected[-1:]]))


def test_converges_and_zero_noise_sample_is_mean():
    c = M3P2I(cfg(), seed=0)
    ev = quadratic_evaluator({"a": 2.0})
    for _ in range(40):
        r = c.step([Alternative("a")], ev)
    assert r.command[0] == pytest.approx(2.0, abs=0.15)
    controls, _ = c.sample([Alternative("a")])
    np.testing.assert_array_equal(controls[63], np.clip(c.means["a"], -3, 3))


def test_dominant_alternative_takes_the_weight_and_bounds_hold():
    c = M3P2I(cfg(), seed=0)
    good, bad = Alternative("good"), Alternative("bad", u_min=(-3.0,), u_max=(-2.0,))
    ev = quadratic_evaluator({"good": 1.0, "bad": 1.0})
    for _ in range(20):
        r = c.step([good, bad], ev)
    assert r.report.shares["good"] > 0.99
    assert r.report.shares["good"] + r.report.shares["bad"] == pytest.approx(1.0)
    assert r.command[0] == pytest.approx(1.0, abs=0.2)
    controls, groups = c.sample([good, bad])
    assert controls[groups[1].start : groups[1].stop].max() <= -2.0
    assert 3.0 <= r.report.alternatives[0].eta <= 10.0


def test_new_alternative_starts_from_blended_mean_and_old_is_forgotten():
    c = M3P2I(cfg(), seed=0)
    ev = quadratic_evaluator({"a": 2.0, "b": -1.0})
    for _ in range(10):
        c.step([Alternative("a")], ev)
    blended = c.u.copy()
    c.sample([Alternative("a"), Alternative("b")])
    np.testing.assert_array_equal(c.means["b"], blended)
    c.sample([Alternative("b")])
    assert "a" not in c.means


def test_noise_scale_scales_the_alternatives_noise():
    """Same sampler stream: an alternative at noise_scale 0.5 deviates half as much from
    its mean as at 1; a wide scale is still clipped to the bounds; 0 is refused."""
    wide = cfg(u_min=[-100.0], u_max=[100.0])
    plain, _ = M3P2I(wide, seed=5).sample([Alternative("a")])
    half, _ = M3P2I(wide, seed=5).sample([Alternative("a", noise_scale=0.5)])
    np.testing.assert_allclose(half, 0.5 * plain)
    assert np.abs(plain).max() > 1.0
    clipped, _ = M3P2I(cfg(), seed=5).sample([Alternative("a", noise_scale=10.0)])
    assert np.abs(clipped).max() <= 3.0
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="noise_scale"):
            Alternative("a", noise_scale=bad)


def test_noise_drawn_ahead_is_the_noise_drawn_then():
    """prepare() draws the next iteration's noise early: the same samples as drawing it in
    sample(); for other sample counts sample() draws anew, and a reset forgets it."""
    alts = [Alternative("a"), Alternative("b")]
    ahead, now = M3P2I(cfg(), seed=3), M3P2I(cfg(), seed=3)
    for _ in range(3):
        ahead.prepare(alts)
        np.testing.assert_array_equal(ahead.sample(alts)[0], now.sample(alts)[0])
    ahead.prepare(alts)
    fewer, _ = ahead.sample([Alternative("a")])
    assert fewer.shape[0] == ahead.samples_of(Alternative("a"))
    ahead.prepare(alts)
    ahead.reset()
    assert ahead._ready is None


def test_alternatives_may_ask_for_their_own_sample_count():
    c = M3P2I(cfg(), seed=0)
    controls, groups = c.sample([Alternative("a", samples=20), Alternative("b")])
    assert [(g.key, g.start, g.stop) for g in groups] == [("a", 0, 20), ("b", 20, 84)]
    assert controls.shape == (84, 8, 1)
    np.testing.assert_array_equal(controls[19], np.clip(c.means["a"], -3, 3))  # noise-free
    with pytest.raises(ValueError, match="effective-sample band"):
        c.sample([Alternative("a", samples=5)])
    with pytest.raises(ValueError, match="samples"):
        Alternative("a", samples=1)


def test_fine_copy_settles_closer_than_the_wide_alternative_alone():
    """A wide and a fine alternative on the same cost (the pick-place single-plan copy):
    the blend ends nearer the optimum than the wide one alone, and converges as fast."""
    big = cfg(sampler=SamplerConfig(sigma=[2.0]))

    def final_error(alts):
        c = M3P2I(big, seed=1)
        ev = quadratic_evaluator({a.key: 1.0 for a in alts})
        errs = []
        for i in range(60):
            r = c.step(alts, ev)
            if i >= 30:
                errs.append(abs(r.command[0] - 1.0))
        return float(np.mean(errs))

    alone = final_error([Alternative("a")])
    both = final_error([Alternative("a"), Alternative("a~fine", noise_scale=0.2)])
    assert both < 0.5 * alone


def test_diverged_samples_never_reach_the_command():
    c = M3P2I(cfg(), seed=0)

    def evaluate(controls, groups):
        out = ((controls - 1.0) ** 2).sum(-1)
        out[::2] = np.nan
        out[1::4] = np.inf
        return Evaluation(out)

    r = c.step([Alternative("a")], evaluate)
    assert np.isfinite(r.command).all() and r.report.diverged > 0


def test_config_errors_name_the_field():
    with pytest.raises(ValidationError, match="eta_bounds"):
        ControllerConfig(eta_bounds=(10.0, 3.0))
    with pytest.raises(ValidationError, match="u_min"):
        ControllerConfig(u_min=[1.0, 1.0], u_max=[0.0, 0.0])
    with pytest.raises(ValidationError, match="horizon"):
        ControllerConfig(horizon=0)
