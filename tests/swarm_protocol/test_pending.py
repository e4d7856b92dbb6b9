"""What senders keep for an observer that is away, until it acknowledges it."""

import pytest

from swarm_protocol.pending import Pending


def test_items_stay_until_their_robot_acknowledges_them():
    p = Pending(100)
    for robot in (0, 1):
        for ev in range(5):
            p.add(robot, ev, f"{robot}-{ev}")
    assert p.acknowledge({0: 3}) == 3  # robot 0's evaluations 0, 1, 2 are written
    assert [(r, e) for r, e, _ in p] == [(0, 3), (0, 4)] + [(1, e) for e in range(5)]
    assert p.of(1) == [f"1-{e}" for e in range(5)]
    assert p.acknowledge({0: 3}) == 0  # the same progress again releases nothing more
    p.acknowledge({0: 5, 1: 5, 7: 2})  # a robot it never held is harmless
    assert len(p) == 0


def test_a_redone_evaluation_replaces_its_earlier_item():
    p = Pending(10)
    p.add(0, 4, "first try")
    p.add(0, 4, "redone")
    assert list(p) == [(0, 4, "redone")]


def test_past_the_bound_the_oldest_item_is_evicted_and_counted():
    p = Pending(3)
    assert all(p.add(0, ev, ev) for ev in range(3))
    assert p.add(0, 3, 3) is False
    assert p.evicted == 1 and [e for _, e, _ in p] == [1, 2, 3]
    with pytest.raises(ValueError):
        Pending(0)
