"""core/numerics.py: glibc's functions to the bit, products summed in a fixed order, the
exact solve. That these give the same bits on other hosts is what the golden episodes
check under each numerics setting (tests/stack/test_golden.py)."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from m3p2i_aip.core import numerics


def test_exp_and_log_are_glibcs_to_the_bit():
    x = np.random.default_rng(0).uniform(-700.0, 700.0, 20_000)
    assert numerics.exp(x).tolist() == [math.exp(v) for v in x]
    pos = np.abs(x) + 1e-300
    assert numerics.log(pos).tolist() == [math.log(v) for v in pos]
    assert numerics.exp(x.reshape(100, 200)).shape == (100, 200)
    with np.errstate(over="ignore"):
        assert float(numerics.exp(0.0)) == 1.0 and np.isposinf(numerics.exp(1000.0))
    assert numerics.exp(-np.inf) == 0.0 and np.isnan(numerics.exp(np.nan))


def test_log_outside_its_domain_is_minus_inf_and_nan():
    with np.errstate(divide="ignore", invalid="ignore"):
        out = numerics.log(np.array([0.0, -1.0, 1.0]))
    assert np.isneginf(out[0]) and np.isnan(out[1]) and out[2] == 0.0


def test_dot_is_the_product_summed_over_the_last_axis():
    rng = np.random.default_rng(1)
    m, v = rng.normal(size=(40, 15)), rng.normal(size=15)
    assert numerics.dot(m, v).shape == (40,)
    np.testing.assert_allclose(numerics.dot(m, v), m @ v, rtol=1e-13, atol=1e-14)
    a = rng.normal(size=(6, 7))
    np.testing.assert_allclose(numerics.dot(a[:, None], a[None]), a @ a.T, rtol=1e-13)
    assert float(numerics.dot(v, v)) == pytest.approx(float(v @ v), rel=1e-14)


def test_weighted_rows_adds_the_rows_in_order():
    rng = np.random.default_rng(2)
    w, rows = rng.random(50), rng.normal(size=(50, 4, 3))
    want = w[0] * rows[0]
    for k in range(1, 50):
        want = want + w[k] * rows[k]
    assert np.array_equal(numerics.weighted_rows(w, rows), want)


def test_spline_product_is_the_batched_matrix_product():
    rng = np.random.default_rng(3)
    basis, knots = rng.normal(size=(15, 5)), rng.normal(size=(30, 5, 3))
    got = numerics.spline_product(basis, knots)
    assert got.shape == (30, 15, 3)
    np.testing.assert_allclose(got, np.matmul(basis, knots), rtol=1e-12, atol=1e-14)
    want = basis[None, :, 0, None] * knots[:, None, 0, :]
    for j in range(1, 5):
        want = want + basis[None, :, j, None] * knots[:, None, j, :]
    assert np.array_equal(got, want)


def test_norm_sums_the_squares():
    assert numerics.norm(np.array([3.0, 4.0])) == 5.0
    assert numerics.norm(np.zeros(3)) == 0.0
    v = np.random.default_rng(4).normal(size=7)
    assert numerics.norm(v) == pytest.approx(float(np.linalg.norm(v)), rel=1e-15)


@given(st.integers(0, 2**32 - 1), st.integers(1, 8), st.integers(1, 4))
def test_solve_exact_solves_and_rounds_once(seed, n, m):
    """The solution of the rational system, each entry rounded to the nearest float."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n)) + n * np.eye(n)
    b = rng.normal(size=(n, m))
    x = numerics.solve_exact(a, b)
    np.testing.assert_allclose(a @ x, b, rtol=1e-12, atol=1e-12)
    # exact: the residual of the rational solution before rounding is zero, so each
    # rounded entry is within half an ulp of it; check one column in Fractions
    fa = [[Fraction(float(v)) for v in row] for row in a]
    for i in range(n):
        residual = sum(fa[i][j] * Fraction(float(x[j, 0])) for j in range(n))
        slack = sum(abs(fa[i][j]) * Fraction(float(abs(np.spacing(x[j, 0])))) for j in range(n))
        assert abs(residual - Fraction(float(b[i, 0]))) <= slack


def test_solve_exact_refuses_bad_shapes_and_singular_systems():
    with pytest.raises(ValueError, match="singular"):
        numerics.solve_exact(np.ones((2, 2)), np.ones((2, 1)))
    with pytest.raises(ValueError, match=r"\(n, n\)"):
        numerics.solve_exact(np.ones((2, 3)), np.ones((2, 1)))
