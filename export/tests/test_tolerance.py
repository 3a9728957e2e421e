"""The comparison helper fails on what would hide a broken result: NaN, Inf, a short array."""

import numpy as np
import pytest
import torch
from tolerance import EPS32, assert_close, rel_err


def test_close_values_pass_relative_to_the_magnitude():
    want = np.array([6.7, -3.0, 0.5])
    assert_close(want * (1 + 4 * EPS32), want, 16 * EPS32)
    assert_close(torch.tensor(want), want, 0.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_value_fails_on_either_side(bad):
    want = np.array([1.0, 2.0, 3.0])
    got = want.copy()
    got[1] = bad
    for a, b in ((got, want), (want, got), (got, got)):
        assert rel_err(a, b) == np.inf
        with pytest.raises(AssertionError, match="non-finite"):
            assert_close(a, b, 1.0)


def test_a_short_or_reshaped_array_fails():
    want = np.arange(6.0)
    for got in (want[:5], want.reshape(2, 3)):
        assert rel_err(got, want) == np.inf
        with pytest.raises(AssertionError, match="shape"):
            assert_close(got, want, 1.0)


def test_an_error_above_the_tolerance_fails():
    with pytest.raises(AssertionError, match="relative error"):
        assert_close([7.0 + 1e-4], [7.0], 1e-6)
    with pytest.raises(AssertionError, match="relative error"):
        assert_close([1e-6], [0.0], 1e-3, scale=1e-4)
