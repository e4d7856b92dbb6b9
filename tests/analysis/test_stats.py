"""The claims' statistics: Holm's correction, Vargha-Delaney A12, and when a claim holds."""

import math

import numpy as np
import pytest
from scipy.stats import mannwhitneyu

from analysis import stats


def test_holm_multiplies_the_sorted_p_values_and_keeps_them_monotone():
    # Holm (1979) by hand: sorted 0.01, 0.02, 0.04, 0.30 with m = 4 -> 0.04, 0.06, 0.08, 0.30
    got = stats.holm([0.04, 0.01, 0.30, 0.02])
    assert got == pytest.approx([0.08, 0.04, 0.30, 0.06])
    # a later p-value never gets a smaller adjusted one than an earlier (step-down maximum)
    assert stats.holm([0.01, 0.011]) == pytest.approx([0.02, 0.02])
    assert stats.holm([0.6, 0.9]) == [1.0, 1.0]
    got = stats.holm([math.nan, 0.02, 0.5])
    assert math.isnan(got[0]) and got[1:] == pytest.approx([0.04, 0.5])


def test_a12_is_the_chance_a_beats_b_with_ties_counting_half():
    assert stats.a12([3, 4], [1, 2]) == 1.0
    assert stats.a12([1, 2], [3, 4]) == 0.0
    assert stats.a12([1, 2], [1, 2]) == 0.5
    assert stats.a12([2], [1, 2, 3]) == pytest.approx((1 + 0.5) / 3)
    rng = np.random.default_rng(0)
    a, b = rng.normal(1, 1, 11), rng.normal(0, 1, 11)
    u = mannwhitneyu(a, b).statistic  # scipy's U of the first sample: A12 = U / (n m)
    assert stats.a12(a, b) == pytest.approx(u / 121)


def test_mann_whitney_of_identical_samples_is_no_evidence():
    assert stats.mann_whitney([5.0] * 11, [5.0] * 11) == 1.0
    assert math.isnan(stats.mann_whitney([1.0], [2.0, 3.0]))
    assert stats.mann_whitney(list(range(11)), list(range(20, 31))) < 0.001


def test_when_a_comparison_holds():
    assert stats.holds("greater", 0.01, 0.9) and not stats.holds("greater", 0.01, 0.1)
    assert not stats.holds("greater", 0.2, 0.9)
    assert stats.holds("less", 0.01, 0.1) and not stats.holds("less", 0.01, 0.9)
    # not worse: not significantly lower, and A12 >= 0.44 (a small effect the wrong way at most)
    assert stats.holds("not_worse", 0.9, 0.5) and stats.holds("not_worse", 0.9, 0.44)
    assert not stats.holds("not_worse", 0.9, 0.40)  # not significant, but a medium effect
    assert not stats.holds("not_worse", 0.01, 0.2)  # significantly worse
    assert stats.holds("not_worse", 0.01, 0.8)  # significantly better is not worse
    assert not stats.holds("greater", math.nan, 0.9)
    with pytest.raises(ValueError, match="kind"):
        stats.holds("bigger", 0.01, 0.9)
