"""What senders keep for an observer that is away, until it acknowledges it."""

import itertools

import pytest

from swarm_protocol.pending import Pending


def test_items_stay_until_their_robot_acknowledges_them():
    p = Pending(100)
    for robot in (0, 1):
        for ev in range(5):
            p.add(robot, ev, f"{robot}-{ev}", 0.0)
    assert p.acknowledge({0: 3}) == 3  # robot 0's evaluations 0, 1, 2 are written
    assert [(r, e) for r, e, _ in p] == [(0, 3), (0, 4)] + [(1, e) for e in range(5)]
    assert p.of(1) == [f"1-{e}" for e in range(5)]
    assert p.acknowledge({0: 3}) == 0  # the same progress again releases nothing more
    p.acknowledge({0: 5, 1: 5, 7: 2})  # a robot it never held is harmless
    assert len(p) == 0


def test_a_redone_evaluation_replaces_its_earlier_item():
    p = Pending(10)
    p.add(0, 4, "first try", 0.0)
    p.add(0, 4, "redone", 1.0)
    assert list(p) == [(0, 4, "redone")]


def test_past_the_bound_the_oldest_item_is_evicted_and_counted():
    p = Pending(3)
    assert all(p.add(0, ev, ev, 0.0) for ev in range(3))
    assert p.add(0, 3, 3, 0.0) is False
    assert p.evicted == 1 and [e for _, e, _ in p] == [1, 2, 3]
    with pytest.raises(ValueError):
        Pending(0)


def test_an_item_unacknowledged_past_its_wait_is_overdue_with_a_doubling_wait():
    p = Pending(10, resend_after_s=5.0, resend_max_s=30.0)
    p.add(0, 0, "a", 0.0)
    p.add(1, 0, "b", 3.0)
    assert p.overdue(4.9) == []
    assert p.overdue(5.0) == [(0, 0, "a")]  # lost on the way, most likely: send it again
    assert p.overdue(8.0) == [(1, 0, "b")]
    assert p.acknowledge({1: 1}) == 1  # b arrived this time
    assert p.overdue(14.9) == []  # a's next wait is 10 s
    assert p.overdue(15.0) == [(0, 0, "a")]
    times = [15] + [t for t in range(16, 300) if p.overdue(float(t))]
    assert [b - a for a, b in itertools.pairwise(times)] == [20, 30, 30, 30, 30, 30, 30, 30, 30]
    p.acknowledge({0: 1})
    assert p.overdue(1e6) == [] and len(p) == 0


def test_a_redone_evaluation_starts_its_wait_again():
    p = Pending(10, resend_after_s=5.0)
    p.add(0, 0, "first try", 0.0)
    p.add(0, 0, "redone", 4.0)
    assert p.overdue(5.0) == [] and p.overdue(9.0) == [(0, 0, "redone")]
    with pytest.raises(ValueError):
        Pending(10, resend_after_s=10.0, resend_max_s=5.0)
