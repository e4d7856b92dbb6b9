"""The agent node's side of result delivery: a report the observer leaves unconfirmed is sent
again, later and later, until the observer's progress confirms it.

A real AgentNode on a loopback zenoh router; its report publishers are replaced by catchers.
"""

import time

import numpy as np
import pytest

from robot_agent.agent import AgentBatch, AgentConfig
from robot_agent.node import AgentNode
from swarm_protocol import codec
from swarm_protocol.keys import Keys
from swarm_protocol.messages import EvalReport


class Caught:
    def __init__(self) -> None:
        self.sent: list[int] = []

    def put(self, payload: bytes) -> None:
        self.sent.append(codec.decode(payload, "eval", robot_id=0).evaluation)


@pytest.fixture
def node(router_session):
    agent = AgentBatch([0], ["curiosity"], [np.random.SeedSequence(0)], config=AgentConfig(3, 5))
    n = AgentNode(router_session, Keys("node"), agent, agent_id="agent-0", checkpoint_dir=None)
    n._eval_pubs[0] = Caught()
    return n


def report(evaluation: int) -> EvalReport:
    return EvalReport(0, evaluation, 5 * (evaluation + 1), 1.0, 0.5, 0.2, "accepted", False, 0, 3)


def test_an_unconfirmed_report_is_sent_again_later_and_later_until_confirmed(node):
    pub = node._eval_pubs[0]
    node._observers = 1
    t0 = time.monotonic()
    node._checkpoint([report(0)])
    node._publish_outbox()
    assert pub.sent == [0]
    wait = node._pending.resend_after_s
    node._resend_overdue(t0 + wait / 2)
    assert pub.sent == [0]  # not yet: the observer may still be writing it
    node._resend_overdue(t0 + wait + 0.5)
    assert pub.sent == [0, 0]  # lost on the way, it seems
    node._resend_overdue(t0 + 2 * wait)
    assert pub.sent == [0, 0]  # the next wait is twice as long
    node._resend_overdue(t0 + 3.5 * wait)
    assert pub.sent == [0, 0, 0]
    node._progress = {0: 1}  # the observer's word: evaluation 0 is written
    node._resend_overdue(t0 + 100 * wait)
    assert pub.sent == [0, 0, 0] and len(node._pending) == 0


def test_no_report_is_sent_again_while_no_observer_is_there(node):
    pub = node._eval_pubs[0]
    t0 = time.monotonic()
    node._checkpoint([report(0)])
    node._publish_outbox()
    node._resend_overdue(t0 + 100 * node._pending.resend_after_s)
    assert pub.sent == [0]  # an observer that comes back is given it then


def test_a_lingering_agent_sends_its_lost_last_report_again(node):
    pub = node._eval_pubs[0]
    node._observers = 1
    node._pending.resend_after_s = 0.05
    node._checkpoint([report(2)])
    node._publish_outbox()
    node.observer_wait_s = 2.3
    start = time.monotonic()
    node._linger()  # no observer confirms: it looks once a second, re-sends, then gives up
    assert time.monotonic() - start >= 2.3
    assert len(pub.sent) >= 2 and set(pub.sent) == {2}
