"""The controller's own tanh: accurate, exact at its special values, and the same number
for an element wherever it sits in the array (a vector lane or the loop's scalar tail)."""

import numpy as np
import pytest

from robot_agent.activation import _tanh_rows, tanh


def _ulps(got: np.ndarray, x: np.ndarray) -> np.ndarray:
    """How many units in the last place `got` is from tanh(x) computed in long double."""
    true = np.tanh(x.astype(np.longdouble))
    return np.abs((got - true) / np.spacing(np.abs(true.astype(np.float64)))).astype(float)


def test_tanh_is_within_two_ulps_of_long_double_tanh_over_its_whole_range():
    rng = np.random.default_rng(0)
    x = np.concatenate([
        rng.normal(0, 2, 200_000),
        rng.uniform(-25, 25, 100_000),
        rng.uniform(-0.7, 0.7, 100_000),  # both sides of the switch at 0.625
        np.geomspace(1e-12, 30, 20_000), -np.geomspace(1e-12, 30, 20_000),
    ])  # fmt: skip
    if np.finfo(np.longdouble).nmant < 60:
        pytest.skip("long double is no wider than float64 here: no reference to measure against")
    assert _ulps(tanh(x), x).max() <= 2.0


def test_tanh_special_values():
    x = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-300, -5e-324, 19.5, -19.5, 0.625, -0.625])
    got = tanh(x)
    assert np.array_equal(got[:4], [0.0, 0.0, 1.0, -1.0])
    assert np.signbit(got[1]) and not np.signbit(got[0])  # tanh(-0.0) is -0.0
    assert np.isnan(got[4])
    assert got[5] == 1e-300 and got[6] == -5e-324  # tanh(x) rounds to x near 0
    assert got[7] == 1.0 and got[8] == -1.0
    assert got[9] == -got[10] and abs(got[9] - np.tanh(0.625)) <= 2 * np.spacing(got[9])


def test_tanh_is_odd_and_monotone():
    x = np.sort(np.random.default_rng(1).uniform(0, 20, 50_000))
    up = tanh(x)
    assert np.array_equal(tanh(-x), -up)
    assert np.all(np.diff(up) >= 0) and np.all(np.abs(up) <= 1.0)


def test_an_elements_tanh_does_not_depend_on_where_it_sits_in_the_array():
    """The loop runs four lanes at a time, then one by one: both give the same bits."""
    x = np.random.default_rng(2).normal(0, 3, 4099)
    full = tanh(x)
    kernel = _tanh_rows()
    for start in (0, 1, 3, 5):
        for length in (1, 2, 3, 5, 8, 10, 17, 64):
            part = x[start : start + length].reshape(1, -1).copy()
            kernel(part)
            assert np.array_equal(part[0], full[start : start + length])
    for i, v in enumerate(x[:200]):  # alone: always the scalar tail
        assert tanh(v) == full[i]
