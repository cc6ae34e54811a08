"""Halton-spline sampler: shapes, statistics, smoothness, determinism."""

import numpy as np
from m3p2i_aip.services.m3p2i.config import SamplerConfig
from m3p2i_aip.services.m3p2i.sampler import HaltonSplineSampler, spline_basis


def test_shapes_and_std():
    s = HaltonSplineSampler(SamplerConfig(sigma=[3.0, 1.0]), horizon=15, nu=2, seed=1)
    eps = s.sample(2000)
    assert eps.shape == (2000, 15, 2)
    knot_std = eps[:, 0].std(axis=0)  # step 0 is a knot: its std is sigma
    np.testing.assert_allclose(knot_std, [3.0, 1.0], rtol=0.05)
    assert abs(eps.mean()) < 0.05


def test_basis_interpolates_knots():
    b = spline_basis(15, 4, 2)
    assert b.shape == (15, 5)
    np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-9)  # partition of unity
    for j, t in enumerate(range(0, 15, 4)):
        np.testing.assert_allclose(b[t], np.eye(5)[j], atol=1e-9)


def test_smoother_than_white_noise():
    eps = HaltonSplineSampler(SamplerConfig(sigma=[1.0]), 15, 1, seed=0).sample(500)[..., 0]
    white = np.random.default_rng(0).standard_normal(eps.shape)
    rough = lambda x: np.abs(np.diff(x, axis=1)).mean() / x.std()  # noqa: E731
    assert rough(eps) < 0.5 * rough(white)


def test_deterministic_by_seed_and_fresh_per_draw():
    a = HaltonSplineSampler(SamplerConfig(), 15, 2, seed=7)
    b = HaltonSplineSampler(SamplerConfig(), 15, 2, seed=7)
    c = HaltonSplineSampler(SamplerConfig(), 15, 2, seed=8)
    x1, x2 = a.sample(10), a.sample(10)
    np.testing.assert_array_equal(x1, b.sample(10))
    assert not np.allclose(x1, x2)
    assert not np.allclose(x1, c.sample(10))
