"""The world server's node on a loopback zenoh router, driven event by event: acts are taken
from the agents that are members and dropped, counted, from any other key.

Its sense publishers are replaced by ones that keep what they were given, so the test reads
each agent's sense of every tick without agents of its own.
"""

import time

import pytest

from robot_agent.agent import AgentBatch, AgentConfig, robot_seed
from swarm_protocol import codec
from swarm_protocol.config import RunConfig
from swarm_protocol.keys import Keys
from world_server.node import WorldNode
from world_server.world import World

KEYS = Keys("node")


class Kept:
    def __init__(self, senses: dict, agent_id: str) -> None:
        self.senses, self.agent_id = senses, agent_id

    def put(self, payload: bytes | bytearray) -> None:
        self.senses[self.agent_id] = bytes(payload)  # a copy, as a zenoh put makes

    def undeclare(self) -> None:
        self.senses.pop(self.agent_id, None)


@pytest.fixture
def world_node(router_session):
    node = WorldNode(router_session, KEYS, World("hard"), RunConfig(evaluations=3, steps=20))
    node.senses = {}

    declare_sense = node.shards.on_joined

    def declare(agent_id: str) -> None:
        declare_sense(agent_id)
        node._sense_pubs.pop(agent_id).undeclare()
        node._sense_pubs[agent_id] = Kept(node.senses, agent_id)

    node.shards.on_joined = declare
    return node


def _join(node, agent_id, robots):
    node._handle(("alive", True, KEYS.agent_alive(agent_id, robots)), time.monotonic())


def _answer(node, agents):
    """Every agent answers the sense it holds; returns the ticks they answered."""
    ticks = []
    for agent_id, agent in agents.items():
        sense = codec.decode(node.senses.pop(agent_id), "sense", robot_ids=agent.robot_ids)
        act, _ = agent.act(sense, copy=False)
        ticks.append(sense.tick)
        node._handle(("act", KEYS.act(agent_id), codec.encode(act)), time.monotonic())
    return ticks


def _agent(robot):
    return AgentBatch([robot], ["curiosity"], [robot_seed(0, robot)], config=AgentConfig(3, 20))


def test_acts_are_taken_from_members_only_also_after_one_left(world_node):
    node = world_node
    agents = {"agent-0": _agent(0), "agent-1": _agent(1)}
    _join(node, "agent-0", (0,))
    _join(node, "agent-1", (1,))
    for tick in range(5):
        assert _answer(node, agents) == [tick, tick]  # each act taken: the next sense came
    assert node.clock.tick == 5
    assert not node.drops.counts

    held = node.senses["agent-1"]  # its sense of tick 5, answered only after it left
    node._handle(("alive", False, KEYS.agent_alive("agent-1", (1,))), time.monotonic())
    left = agents.pop("agent-1")
    act, _ = left.act(codec.decode(held, "sense", robot_ids=(1,)))
    node._handle(("act", KEYS.act("agent-1"), codec.encode(act)), time.monotonic())
    assert node.drops.counts == {"unknown-agent": 1}  # its key was known: it left since

    node._handle(("act", "swarm/node/agent/x/y/act", codec.encode(act)), time.monotonic())
    assert node.drops.counts == {"unknown-agent": 1, "foreign-key": 1}
    for tick in range(5, 8):
        assert _answer(node, agents) == [tick]  # agent-0 alone goes on

    agents["agent-1"] = _agent(1)  # back, a new process with the same id
    _join(node, "agent-1", (1,))
    for _ in range(3):
        ticks = _answer(node, agents)
        assert len(ticks) == 2 and ticks[0] == ticks[1]
    assert node.drops.counts == {"unknown-agent": 1, "foreign-key": 1}


def _trace_payload(rid, evaluation):
    import numpy as np

    from swarm_protocol.messages import TraceMessage

    cells = np.array([1, 2], dtype=np.uint16)
    return codec.encode(
        TraceMessage(rid, evaluation, 99, cells, cells, (50.0, 50.0), 0.0, 10.0, False, 9.0)
    )


def test_traces_unconfirmed_at_a_stop_are_given_again_by_the_next_world(router_session, tmp_path):
    from world_server.node import KEPT_TRACES

    run = RunConfig(evaluations=3, steps=20)
    first = WorldNode(router_session, KEYS, World("hard"), run, keep_dir=tmp_path)
    for rid, evaluation in ((0, 0), (0, 1), (1, 0)):
        first.outbox.add(rid, evaluation, _trace_payload(rid, evaluation), time.monotonic())
    first.outbox.acknowledge({0: 1})  # the observer wrote robot 0's evaluation 0
    first.close()
    assert (tmp_path / KEPT_TRACES).exists()
    again = WorldNode(router_session, KEYS, World("hard"), run, keep_dir=tmp_path)
    resent = sorted((r, e, bytes(p)) for r, e, p in again.outbox.observer_came())
    assert resent == [(0, 1, _trace_payload(0, 1)), (1, 0, _trace_payload(1, 0))]
    again.outbox.acknowledge({0: 2, 1: 1})
    again.close()
    assert not (tmp_path / KEPT_TRACES).exists()  # nothing left unconfirmed


def test_a_garbled_file_of_kept_traces_is_a_counted_drop_not_a_crash(router_session, tmp_path):
    from world_server.node import KEPT_TRACES

    run = RunConfig(evaluations=3, steps=20)
    for garbage in (b"\x00garbage", codec.packb({"a": 1}), codec.packb([[0, b"xx"]])):
        (tmp_path / KEPT_TRACES).write_bytes(garbage)
        node = WorldNode(router_session, KEYS, World("hard"), run, keep_dir=tmp_path)
        assert node.drops.counts == {"bad-kept-traces": 1}
        assert len(node.outbox) == 0
        node.close()
