"""The discovery table: bytes round trip, merging conserves visits."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.clustering import epsilon_means
from robot_agent.sms_table import SmsTable


def _table(seed, n=80, eps=0.4, d=10):
    c, counts, _ = epsilon_means(np.random.default_rng(seed).random((n, d)), eps)
    return SmsTable(eps, d, c, counts * 3)


def test_bytes_round_trip():
    t = _table(1)
    back = SmsTable.from_bytes(t.to_bytes())
    assert np.array_equal(back.centroids, t.centroids) and np.array_equal(back.counts, t.counts)
    assert back.epsilon == t.epsilon and back.entropy() == t.entropy()


@pytest.mark.parametrize("data", [b"", b"\x00\x01", b"\x81\xa6format\x02", b"\xc1"])
def test_garbage_bytes_are_a_clear_error(data):
    with pytest.raises(ValueError, match="bad sms table"):
        SmsTable.from_bytes(data)


@settings(max_examples=50, deadline=None)
@given(a=st.integers(0, 10_000), b=st.integers(0, 10_000), cap=st.none() | st.integers(1, 50))
def test_merge_conserves_the_total_count(a, b, cap):
    ta, tb = _table(a, n=60), _table(b, n=40)
    merged = ta.merge(tb, max_clusters=cap)
    assert merged.total == ta.total + tb.total
    if cap is not None:
        assert len(merged) <= max(cap, len(ta))
    assert np.array_equal(merged.centroids[: len(ta)], ta.centroids)


def test_merge_adds_counts_of_matching_states_and_appends_new_ones():
    d = 2
    a = SmsTable(0.4, d, np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([5, 7]))
    b = SmsTable(0.4, d, np.array([[0.1, 0.0], [3.0, 3.0]]), np.array([2, 4]))
    m = a.merge(b)
    assert m.counts.tolist() == [7, 7, 4]
    assert np.array_equal(m.centroids[2], [3.0, 3.0])
    same = a.merge(a)
    assert same.counts.tolist() == [10, 14] and len(same) == 2
