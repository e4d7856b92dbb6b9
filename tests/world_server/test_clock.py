"""The world server's lockstep clock, driven event by event without agent processes.

A real WorldNode on a loopback zenoh router; agents are played by the test: their liveliness
and acts are handed to the node as the events its callbacks would enqueue, and the senses it
publishes are caught on the members' publishers.
"""

import time

import numpy as np
import zenoh

from swarm_protocol import codec
from swarm_protocol.config import RunConfig
from swarm_protocol.keys import Keys
from swarm_protocol.messages import Act, ObserverProgress
from swarm_protocol.pending import Pending
from world_server.node import WorldNode
from world_server.world import World

STEPS = 50


class Caught:
    """Stands in for a member's sense publisher: every (agent, tick) sent, in order."""

    def __init__(self, agent_id: str, log: list) -> None:
        self.agent_id, self.log = agent_id, log

    def put(self, payload: bytes) -> None:
        self.log.append((self.agent_id, codec.decode(payload, "sense").tick))

    def undeclare(self) -> None:
        pass


def make_node(session, mode, agents, *, own_shard_robots=1, act_timeout_s=1.0, snapshot_every=0):
    keys = Keys("clock")
    node = WorldNode(
        session,
        keys,
        World("hard", mode=mode),
        RunConfig(evaluations=3, steps=STEPS, protocol="paper"),
        act_timeout_s=act_timeout_s,
        snapshot_every=snapshot_every,
        own_shard_robots=own_shard_robots,
    )
    sent: list[tuple[str, int]] = []
    for agent_id, robots in agents.items():
        node._handle(("alive", zenoh.SampleKind.PUT, keys.agent_alive(agent_id, robots)))
        node.members[agent_id].publisher = Caught(agent_id, sent)
    return node, keys, sent


def catch_traces(node) -> list:
    """Every trace the node publishes from now on, decoded, in order."""
    traced = []

    class Pub:
        def put(self, payload):
            traced.append(codec.decode(payload, "trace"))

    node._trace_pub = lambda rid: Pub()
    return traced


def act(node, keys, agent_id, tick, command=(1.0, 0.0), step=0, evaluation=0):
    robots = node.members[agent_id].robot_ids
    k = len(robots)
    payload = codec.encode(
        Act(
            tick,
            robots,
            np.tile(np.asarray(command, float), (k, 1)),
            np.full(k, evaluation, np.int64),
            np.full(k, step, np.int64),
            np.zeros(k, bool),
        )
    )
    node._handle(("act", keys.act(agent_id), payload))
    node._advance()


def test_isolated_agents_step_on_their_own_at_most_one_tick_ahead(router_session):
    node, keys, sent = make_node(router_session, "isolated", {"a": (0, 1), "b": (2, 3)})
    node._advance()
    assert sorted(sent) == [("a", 0), ("b", 0)]
    sent.clear()
    act(node, keys, "a", 0)
    assert sent == [("a", 1)]  # a's robots stepped while b still computes
    assert node.tick == 0
    act(node, keys, "a", 1)
    assert sent == [("a", 1)]  # a is a tick ahead of b: it waits
    act(node, keys, "b", 0)
    # b steps, the barrier reaches tick 1, and a (whose act of tick 1 is in) steps at once
    assert sent == [("a", 1), ("b", 1), ("a", 2)]
    assert node.tick == 1
    shard_a, shard_b = node.members["a"].shard, node.members["b"].shard
    assert shard_a is not shard_b and (shard_a.tick, shard_b.tick) == (2, 1)
    # every robot moved once per step it was stepped, and only then
    assert np.allclose(shard_b.trans[node.members["b"].index], 1.0)


def test_a_shared_arena_waits_for_every_agent(router_session):
    node, keys, sent = make_node(router_session, "shared", {"a": (0,), "b": (1,)})
    node._advance()
    sent.clear()
    act(node, keys, "a", 0)
    assert sent == []
    act(node, keys, "b", 0)
    assert sorted(sent) == [("a", 1), ("b", 1)]
    assert node.tick == 1 and node.members["a"].shard is node.members["b"].shard


def test_small_agents_of_an_isolated_arena_share_a_shard(router_session):
    node, keys, sent = make_node(
        router_session, "isolated", {"a": (0,), "b": (1,), "c": (2, 3, 4)}, own_shard_robots=3
    )
    a, b, c = (node.members[x] for x in "abc")
    assert a.shard is b.shard and c.shard is not a.shard
    node._advance()
    sent.clear()
    act(node, keys, "a", 0)
    act(node, keys, "c", 0)
    assert sent == [("c", 1)]
    act(node, keys, "b", 0)
    assert sorted(sent[1:]) == [("a", 1), ("b", 1)]


def test_an_agent_that_misses_its_act_is_left_out_probed_and_taken_back(router_session):
    node, keys, sent = make_node(
        router_session, "isolated", {"a": (0,), "b": (1,)}, act_timeout_s=0.5
    )
    node._advance()
    act(node, keys, "b", 0)
    sent.clear()
    a, b = node.members["a"], node.members["b"]
    assert b.deadline > a.deadline  # b's sense of tick 1 went out after a's of tick 0
    node._expire((a.deadline + b.deadline) / 2)
    assert not a.in_barrier and b.in_barrier
    node._advance()  # the barrier is b's alone now
    assert node.tick == 1
    node._probe(b.deadline - 1e-9)
    probe = [t for who, t in sent if who == "a"]
    assert probe and probe[0] > 0  # never the tick a missed: its late act is not the answer
    act(node, keys, "a", 0)
    assert not a.in_barrier
    before = list(sent)
    act(node, keys, "a", probe[0])
    assert a.in_barrier
    new = [t for who, t in sent[len(before) :] if who == "a"]
    assert new and new[0] > probe[0] and new[0] >= node._barrier_tick()
    assert node.drops.counts == {}


def test_an_agent_that_leaves_releases_the_barrier(router_session):
    node, keys, sent = make_node(router_session, "isolated", {"a": (0,), "b": (1,)})
    node._advance()
    act(node, keys, "a", 0)
    act(node, keys, "a", 1)
    sent.clear()
    node._handle(("alive", zenoh.SampleKind.DELETE, keys.agent_alive("b", (1,))))
    node._advance()
    assert sent == [("a", 2)] and node.tick == 2  # a stepped ticks 0 and 1


def test_evaluation_ends_are_traced_with_the_tick_of_their_last_step(router_session):
    node, keys, _ = make_node(router_session, "isolated", {"a": (0,), "b": (1,)})
    traced = catch_traces(node)
    node._advance()
    for t in range(STEPS):
        act(node, keys, "a", t, step=t)
        assert len(traced) == (t == STEPS - 1)  # a's evaluation ends before b steps
        act(node, keys, "b", t, step=t)
    got = sorted((tr.robot_id, tr.evaluation, tr.tick) for tr in traced)
    assert got == [(0, 0, STEPS - 1), (1, 0, STEPS - 1)]
    start = node.world.arena.start_xy
    for m in node.members.values():  # protocol paper: back at the start for the next one
        assert np.allclose(m.shard.world.xy[m.index], start)


def test_an_evaluation_whose_last_act_came_too_late_still_ends_once(router_session):
    node, keys, sent = make_node(
        router_session, "isolated", {"a": (0,), "b": (1,)}, act_timeout_s=0.5
    )
    traced = catch_traces(node)
    node._advance()
    for t in range(STEPS - 1):
        act(node, keys, "a", t, step=t)
        act(node, keys, "b", t, step=t)
    a = node.members["a"]
    node._expire(a.deadline)  # a misses the act of its evaluation's last step
    assert not a.in_barrier
    act(node, keys, "b", STEPS - 1, step=STEPS - 1)
    act(node, keys, "a", STEPS - 1, step=STEPS - 1)  # late: not taken
    assert [(tr.robot_id, tr.evaluation) for tr in traced] == [(1, 0)]
    sent.clear()
    node._probe(a.probed_at + 1.0)
    (probe,) = [t for who, t in sent if who == "a"]
    act(node, keys, "a", probe, step=0, evaluation=1)  # the agent went on to evaluation 1
    assert a.in_barrier
    tick, b = a.sent_tick, node.members["b"]
    act(node, keys, "a", tick, step=1, evaluation=1)
    act(node, keys, "b", b.sent_tick, step=0, evaluation=1)  # the barrier passes `tick`
    assert a.shard.tick == tick + 1
    assert [(tr.robot_id, tr.evaluation, tr.tick) for tr in traced][1:] == [(0, 0, tick)]
    act(node, keys, "a", tick + 1, step=2, evaluation=1)
    act(node, keys, "b", b.sent_tick, step=1, evaluation=1)
    assert a.shard.tick == tick + 2 and len(traced) == 2


def test_a_trace_the_observer_leaves_unconfirmed_is_sent_again_until_confirmed(router_session):
    node, keys, _ = make_node(router_session, "shared", {"a": (0,)})
    traced = catch_traces(node)

    def evaluations():
        return [tr.evaluation for tr in traced]

    node._history = Pending(10, resend_after_s=0.05, resend_max_s=0.05)
    node._advance()
    for t in range(STEPS):
        act(node, keys, "a", t, step=t)
    assert evaluations() == [0]

    def one_second_later():
        time.sleep(0.06)
        node._status_time -= 1.0
        node._each_second()

    one_second_later()
    assert evaluations() == [0]  # no observer there: it gets every trace when it comes
    node._handle(("observer", True))
    assert evaluations() == [0, 0]
    one_second_later()
    assert evaluations() == [0, 0, 0]  # it is there, and lacks it: lost on the way, it seems
    node._handle(("progress", "", codec.encode(ObserverProgress({0: 1}))))
    one_second_later()
    assert evaluations() == [0, 0, 0]  # written: no more
    node._handle(("observer", True))  # a restarted observer's token, before its old one goes
    node._handle(("observer", False))
    for t in range(STEPS, 2 * STEPS):
        act(node, keys, "a", t, step=t - STEPS, evaluation=1)
    assert evaluations() == [0, 0, 0, 1]
    one_second_later()
    assert evaluations() == [0, 0, 0, 1, 1]  # an observer is there still


def test_snapshots_hold_every_robot_after_the_same_tick_though_shards_run_ahead(router_session):
    node, keys, _ = make_node(router_session, "isolated", {"a": (0,), "b": (1,)}, snapshot_every=1)
    after: dict[tuple[int, int], np.ndarray] = {}  # (robot, tick) -> position after that step
    for m in node.members.values():
        shard, original = m.shard, m.shard.step

        def step(*, _shard=shard, _original=original, _rid=m.robot_ids[0], _i=m.index, **kw):
            tick = _shard.tick
            ended = _original(**kw)
            after[(_rid, tick)] = _shard.world.xy[_i][0].copy()
            return ended

        shard.step = step
    snaps = []

    class Pub:
        def put(self, payload):
            snaps.append(codec.decode(payload, "snapshot"))

    node._snapshot_pub = Pub()
    node._advance()
    turn = [0.0, 5.0, -5.0, 10.0, 0.0, -10.0]
    act(node, keys, "a", 0, command=(2.0, turn[0]))
    for t in range(5):  # a's act of t + 1 is in when b's of t comes: a steps right after b
        act(node, keys, "a", t + 1, command=(2.0, turn[t + 1]))
        act(node, keys, "b", t, command=(1.0, -turn[t]))
        assert node.members["a"].shard.tick == t + 2
    assert [s.tick for s in snaps] == list(range(5))
    for s in snaps:
        assert s.robot_ids == (0, 1)
        for row, rid in enumerate(s.robot_ids):
            assert np.array_equal(s.xy[row], after[(rid, s.tick)])
