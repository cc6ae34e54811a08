"""The warm start moves by the control periods that passed (M3P2I.advance, shift_by):
one period is the update's own one-step shift, to the bit; other times shift u and every
mean by that many steps, fractional ones interpolated."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from m3p2i_aip.core.m3p2i.controller import M3P2I, Alternative, _shift, shift_by

from tests.core.test_m3p2i_controller import cfg, quadratic_evaluator

RAMP = np.arange(8, dtype=np.float64).reshape(8, 1) * np.array([[1.0, -2.0]])


def test_whole_steps_copy_rows_and_one_step_is_the_updates_shift() -> None:
    seq = np.random.default_rng(1).normal(size=(8, 2))
    assert np.array_equal(shift_by(seq, 1.0), _shift(seq))
    assert np.array_equal(shift_by(seq, 1.0 + 1e-12), _shift(seq)), "a lock-step period"
    assert np.array_equal(shift_by(seq, 0.0), seq)
    assert np.array_equal(shift_by(seq, 3.0), np.vstack([seq[3:], np.repeat(seq[-1:], 3, 0)]))
    assert np.array_equal(shift_by(seq, 50.0), np.repeat(seq[-1:], 8, 0))


@given(st.floats(min_value=0.0, max_value=12.0))
def test_a_fractional_shift_interpolates_between_the_rows_around_it(steps: float) -> None:
    out = shift_by(RAMP, steps)
    # on a ramp the interpolation is the ramp at j + steps, held at the end
    want = np.minimum(np.arange(8) + steps, 7.0).reshape(8, 1) * np.array([[1.0, -2.0]])
    np.testing.assert_allclose(out, want, atol=1e-9)


def test_steps_below_zero_are_refused() -> None:
    with pytest.raises(ValueError, match="steps"):
        shift_by(RAMP, -0.5)


def _run(steps: list[float]) -> list[np.ndarray]:
    """A controller iterating with the given advance before each iteration after the
    first; the command of each."""
    c = M3P2I(cfg(horizon=8, alpha_u=0.5), seed=4)
    evaluate = quadratic_evaluator({"a": np.linspace(-2, 2, 8)[:, None], "b": 1.0})
    alts = [Alternative("a"), Alternative("b")]
    out = [c.step(alts, evaluate).command]
    for s in steps:
        c.advance(s)
        out.append(c.step(alts, evaluate).command)
    return out


def test_advance_by_one_period_changes_nothing() -> None:
    plain = M3P2I(cfg(horizon=8, alpha_u=0.5), seed=4)
    evaluate = quadratic_evaluator({"a": np.linspace(-2, 2, 8)[:, None], "b": 1.0})
    alts = [Alternative("a"), Alternative("b")]
    want = [plain.step(alts, evaluate).command for _ in range(4)]
    got = _run([1.0, 1.0 - 1e-13, 1.0 + 1e-13])
    for w, g in zip(want, got, strict=True):
        assert np.array_equal(w, g)


def test_advance_shifts_u_and_every_mean_from_the_last_plan() -> None:
    c = M3P2I(cfg(horizon=8, alpha_u=0.5), seed=4)
    evaluate = quadratic_evaluator({"a": np.linspace(-2, 2, 8)[:, None], "b": 1.0})
    res = c.step([Alternative("a"), Alternative("b")], evaluate)
    shifted = {k: m.copy() for k, m in c.means.items()}  # update's one step
    c.advance(2.5)
    np.testing.assert_allclose(c.u, shift_by(res.plan, 2.5))
    for key, m in shifted.items():
        # 2.5 steps from the plan's time: halfway between rows 1.5 and 2.5 of the
        # one-step-shifted mean (row j of it is row j + 1 of the plan's time)
        np.testing.assert_allclose(c.means[key][:5], 0.5 * (m[1:6] + m[2:7]))
    c.advance(0.0)  # a State of the same time again: the plan as it was evaluated
    np.testing.assert_array_equal(c.u, res.plan)


def test_before_the_first_iteration_and_after_a_reset_nothing_moves() -> None:
    c = M3P2I(cfg(horizon=8), seed=0)
    c.advance(3.0)
    assert np.array_equal(c.u, np.zeros_like(c.u))
    c.step([Alternative("a")], quadratic_evaluator({"a": 1.0}))
    c.reset()
    c.advance(3.0)
    assert np.array_equal(c.u, np.zeros_like(c.u)) and not c.means


def test_plan_from_moves_the_warm_start_by_the_periods_since_the_last_plans_time() -> None:
    c = M3P2I(cfg(horizon=8, alpha_u=0.5), seed=4)
    evaluate = quadratic_evaluator({"a": np.linspace(-2, 2, 8)[:, None], "b": 1.0})
    steps: list[float] = []
    advance = c.advance
    c.advance = lambda s: (steps.append(s), advance(s))[1]  # type: ignore[method-assign]
    c.plan_from(1.0, 0.04)  # before the first iteration: nothing to move
    res = c.step([Alternative("a"), Alternative("b")], evaluate)
    c.plan_from(1.1, 0.04)
    assert steps == [pytest.approx(2.5)]
    np.testing.assert_allclose(c.u, shift_by(res.plan, 2.5))
    c.reset()
    c.plan_from(2.0, 0.04)
    assert len(steps) == 1, "a reset forgets the last plan and its time"
