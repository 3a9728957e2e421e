"""The comparison helper fails on what would hide a broken result: NaN, Inf, a short array."""

import numpy as np
import pytest
import torch
from tolerance import EPS32, assert_close, rel_err

from wint3r_export.fixtures import GOLDEN_RTOL, golden_matches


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


def test_the_fixtures_check_sees_nan_short_arrays_and_real_changes():
    want = np.linspace(-7.0, 7.0, 12).reshape(3, 4).astype(np.float32)
    assert golden_matches(want, want * (1 + GOLDEN_RTOL / 10))
    assert not golden_matches(want, want * (1 + 10 * GOLDEN_RTOL))
    nan = want.copy()
    nan[1, 2] = np.nan
    assert not golden_matches(nan, want) and not golden_matches(want, nan) and not golden_matches(nan, nan)
    assert not golden_matches(want[:2], want)
    assert not golden_matches(want.ravel(), want)
