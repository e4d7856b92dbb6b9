"""The agent node's side of result delivery and of resuming embodied robots.

A real AgentNode on a loopback zenoh router; its report and act publishers are replaced by
catchers, and what the world would send is handed in as senses and control events.
"""

import time

import numpy as np
import pytest

from robot_agent.agent import AgentBatch, AgentConfig
from robot_agent.node import AgentNode
from swarm_protocol import codec
from swarm_protocol.keys import Keys
from swarm_protocol.messages import EvalReport, ObserverProgress, Sense


class Caught:
    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.sent: list = []

    def put(self, payload: bytes) -> None:
        msg = codec.decode(payload, self.kind)
        self.sent.append(msg.evaluation if self.kind == "eval" else msg)


@pytest.fixture
def node(router_session):
    agent = AgentBatch([0], ["curiosity"], [np.random.SeedSequence(0)], config=AgentConfig(3, 5))
    n = AgentNode(router_session, Keys("node"), agent, agent_id="agent-0", checkpoint_dir=None)
    n._eval_pubs[0] = Caught("eval")
    n._act_pub = Caught("act")
    return n


def report(evaluation: int) -> EvalReport:
    return EvalReport(0, evaluation, 5 * (evaluation + 1), 1.0, 0.5, 0.2, "accepted", False, 0, 3)


def sense(tick=0, *, incarnation=1, start_pose=None) -> Sense:
    return Sense(tick, (0,), np.ones((1, 8)), np.zeros(1), np.zeros(1), None, incarnation,
                 start_pose)  # fmt: skip


def test_an_unconfirmed_report_is_sent_again_later_and_later_until_confirmed(node):
    pub = node._eval_pubs[0]
    node.outbox.observers = 1
    t0 = time.monotonic()
    node._checkpoint([report(0)], sense())
    node._publish_outbox()
    assert pub.sent == [0]
    wait = node.outbox.pending.resend_after_s
    node._resend_overdue(t0 + wait / 2)
    assert pub.sent == [0]  # not yet: the observer may still be writing it
    node._resend_overdue(t0 + wait + 0.5)
    assert pub.sent == [0, 0]  # lost on the way, it seems
    node._resend_overdue(t0 + 2 * wait)
    assert pub.sent == [0, 0]  # the next wait is twice as long
    node._resend_overdue(t0 + 3.5 * wait)
    assert pub.sent == [0, 0, 0]
    # the observer's word: evaluation 0 is written
    node._control.put(("progress", codec.encode(ObserverProgress({0: 1}))))
    node._handle_control()
    node._resend_overdue(t0 + 100 * wait)
    assert pub.sent == [0, 0, 0] and len(node.outbox) == 0


def test_no_report_is_sent_again_while_no_observer_is_there(node):
    pub = node._eval_pubs[0]
    t0 = time.monotonic()
    node._checkpoint([report(0)], sense())
    node._publish_outbox()
    node._resend_overdue(t0 + 100 * node.outbox.pending.resend_after_s)
    assert pub.sent == [0]  # an observer that comes back is given it then
    node._control.put(("observer", True))
    node._handle_control()
    assert pub.sent == [0, 0]


def test_a_lingering_agent_sends_its_lost_last_report_again(node):
    pub = node._eval_pubs[0]
    node.outbox.observers = 1
    node.outbox.pending.resend_after_s = 0.05
    node._checkpoint([report(2)], sense())
    node._publish_outbox()
    node.observer_wait_s = 2.3
    start = time.monotonic()
    node._linger()  # no observer confirms: it looks once a second, re-sends, then gives up
    assert time.monotonic() - start >= 2.3
    assert len(pub.sent) >= 2 and set(pub.sent) == {2}


def test_an_embodied_robot_is_placed_again_until_the_world_confirms(node):
    acts = node._act_pub.sent
    assert node._placed(sense(0))  # a first start: no pose to restore, act at once
    pose = np.array([[40.0, 50.0, 1.25]])
    node._checkpoint([report(0)], sense(5, start_pose=pose))
    assert node.pose == [[40.0, 50.0, 1.25]]
    assert not node._placed(sense(9, incarnation=2))  # placed anew: back to the boundary
    (place,) = acts
    assert place.tick == 9 and place.step.tolist() == [-1] and not place.commands.any()
    assert np.array_equal(place.place, pose)
    assert not node._placed(sense(10, incarnation=2))  # no receipt (the act was dropped)
    assert len(acts) == 2 and np.array_equal(acts[1].place, pose)
    assert node._placed(sense(11, incarnation=2, start_pose=pose))  # there: go on
    assert node._placed(sense(12, incarnation=2)) and len(acts) == 2


def test_a_robot_without_a_pose_is_never_placed(node):
    node._checkpoint([report(0)], sense(5))  # protocol paper: the world sends no start pose
    assert node.pose == [None]
    assert node._placed(sense(6, incarnation=3)) and node._act_pub.sent == []
