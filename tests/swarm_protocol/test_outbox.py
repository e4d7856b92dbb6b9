"""The outbox: what world and agents send the observer again, and when."""

from swarm_protocol.outbox import Outbox


def test_items_go_again_to_an_observer_that_comes_and_when_overdue_while_one_is_there():
    box: Outbox[str] = Outbox(10, resend_after_s=1.0, resend_max_s=1.0)
    box.add(0, 0, "trace 0/0", now=0.0)
    assert box.overdue(5.0) == []  # no observer there: it gets every item when it comes
    assert box.observer_came() == [(0, 0, "trace 0/0")]
    assert box.overdue(10.0) == [(0, 0, "trace 0/0")]  # there, and lacks it: lost on the way
    box.acknowledge({0: 1})
    assert box.overdue(20.0) == [] and len(box) == 0  # written: no more
    box.observer_came()  # a restarted observer's token, before its old one goes
    box.observer_went()
    box.add(0, 1, "trace 0/1", now=20.0)
    assert box.overdue(30.0) == [(0, 1, "trace 0/1")]  # an observer is there still
    box.observer_went()
    assert box.overdue(40.0) == []


def test_the_bound_evicts_the_oldest_and_says_so():
    box: Outbox[int] = Outbox(2)
    assert box.add(0, 0, 0, 0.0) and box.add(0, 1, 1, 0.0)
    assert not box.add(0, 2, 2, 0.0)
    assert box.of(0) == [1, 2]
