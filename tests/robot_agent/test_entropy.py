import math

import pytest

from robot_agent.entropy import entropy


@pytest.mark.parametrize(
    "counts, expected",
    [
        ([1, 1, 1, 1], math.log(4)),
        ([5], 0.0),
        ([3, 0, 3, 0], math.log(2)),  # zero counts are ignored
        ([], 0.0),
        ([1, 3], -(0.25 * math.log(0.25) + 0.75 * math.log(0.75))),
        ([2000], 0.0),
    ],
)
def test_entropy_of_hand_computed_counts(counts, expected):
    assert entropy(counts) == pytest.approx(expected, abs=1e-15)
