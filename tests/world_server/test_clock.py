"""The world's clock, event by event, without a router or agent processes.

A `Clock` hands its commands to real `Shards` (WorldLoops), whose senses, traces and ticks
the test catches: agents are played by the test, which joins them and hands in their acts.
"""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from swarm_protocol.config import RunConfig
from swarm_protocol.messages import Act
from world_server.clock import HOUSEKEEPING_S, ActIn, Clock, Joined, Left, Step, Timer
from world_server.shards import Shards
from world_server.world import World

STEPS = 50


class Harness:
    """What the world server's node does with the clock, minus zenoh: every command carried
    out on real shards; senses sent, evaluations ended and ticks passed are recorded."""

    def __init__(self, mode, agents, *, protocol="paper", **clock_kw):
        self.clock = Clock(arena_mode=mode, now=0.0, **clock_kw)
        self.sent: list[tuple[str, int]] = []
        self.traced = []
        self.ticked: list[int] = []
        self.steps: list[tuple[int, int]] = []  # (shard, tick) of every step, in order
        self.log: list = []  # every command, in order
        self.shards = Shards(
            World("hard", mode=mode),
            RunConfig(evaluations=3, steps=STEPS, protocol=protocol),
            goal_radius_units=20.0,
            hold_commands=not self.clock.lockstep,
            send_position=False,
            on_sense=lambda agent, sense: self.sent.append((agent, sense.tick)),
            on_ended=self.traced.append,
            on_ticked=self.ticked.append,
        )
        self.now = 0.0
        for agent_id, robots in agents.items():
            self.handle(Joined(agent_id, robots))

    def handle(self, event, now=None):
        commands = self.clock.handle(event, self.now if now is None else now)
        self.steps += [(c.shard, c.tick) for c in commands if isinstance(c, Step)]
        self.log += commands
        self.shards.carry_out(commands)
        return commands

    def timer(self, now):
        self.now = now
        return self.handle(Timer(), now)

    def act(self, agent_id, tick, command=(1.0, 0.0), step=0, evaluation=0, done=False):
        robots = self.clock.members[agent_id].robot_ids
        k = len(robots)
        act = Act(tick, robots, np.tile(np.asarray(command, float), (k, 1)),
                  np.full(k, evaluation, np.int64), np.full(k, step, np.int64),
                  np.full(k, done))  # fmt: skip
        return self.handle(ActIn(agent_id, act))

    def member(self, agent_id):
        return self.clock.members[agent_id]

    def loop_of(self, agent_id):
        return self.shards.loops[self.member(agent_id).shard]

    def xy(self, agent_id):
        h = self.shards.hosted[agent_id]
        return self.shards.loops[h.shard].world.xy[h.slots]


def test_isolated_agents_step_on_their_own_at_most_one_tick_ahead():
    h = Harness("isolated", {"a": (0, 1), "b": (2, 3)}, own_shard_robots=1)
    assert sorted(h.sent) == [("a", 0), ("b", 0)]
    h.sent.clear()
    h.act("a", 0)
    assert h.sent == [("a", 1)]  # a's robots stepped while b still computes
    assert h.clock.tick == 0
    h.act("a", 1)
    assert h.sent == [("a", 1)]  # a is a tick ahead of b: it waits
    h.act("b", 0)
    # b steps, the barrier reaches tick 1, and a (whose act of tick 1 is in) steps at once
    assert h.sent == [("a", 1), ("b", 1), ("a", 2)]
    assert h.clock.tick == 1
    a, b = h.member("a"), h.member("b")
    assert a.shard != b.shard
    assert (h.clock.shards[a.shard].tick, h.clock.shards[b.shard].tick) == (2, 1)
    # every robot moved once per step it was stepped, and only then
    assert np.allclose(h.loop_of("b").trans[h.shards.hosted["b"].slots], 1.0)


def test_a_shared_arena_waits_for_every_agent():
    h = Harness("shared", {"a": (0,), "b": (1,)})
    h.sent.clear()
    h.act("a", 0)
    assert h.sent == []
    h.act("b", 0)
    assert sorted(h.sent) == [("a", 1), ("b", 1)]
    assert h.clock.tick == 1 and h.member("a").shard == h.member("b").shard


def test_small_agents_of_an_isolated_arena_share_a_shard():
    h = Harness("isolated", {"a": (0,), "b": (1,), "c": (2, 3, 4)}, own_shard_robots=3)
    a, b, c = (h.member(x) for x in "abc")
    assert a.shard == b.shard and c.shard != a.shard
    h.sent.clear()
    h.act("a", 0)
    h.act("c", 0)
    assert h.sent == [("c", 1)]
    h.act("b", 0)
    assert sorted(h.sent[1:]) == [("a", 1), ("b", 1)]


def test_an_agent_that_misses_its_act_is_left_out_probed_and_taken_back():
    h = Harness("isolated", {"a": (0,), "b": (1,)}, act_timeout_s=0.5, own_shard_robots=1)
    h.act("b", 0)
    h.sent.clear()
    a, b = h.member("a"), h.member("b")
    h.now = 0.1
    assert b.deadline >= a.deadline
    h.timer(0.55)  # a's act of tick 0 is overdue (b's of tick 1 too, if it went out at 0)
    assert not a.in_barrier
    h.timer(0.55 + HOUSEKEEPING_S)
    probe = [t for who, t in h.sent if who == "a"]
    assert probe and probe[0] > 0  # never the tick a missed: its late act is not the answer
    h.act("a", 0)
    assert not a.in_barrier  # the late act of tick 0 is not the probe's answer
    before = list(h.sent)
    h.act("a", probe[0])
    assert a.in_barrier
    new = [t for who, t in h.sent[len(before) :] if who == "a"]
    assert new and new[0] > probe[0]
    assert h.clock.drops.counts == {}


def test_an_agent_that_leaves_releases_the_barrier():
    h = Harness("isolated", {"a": (0,), "b": (1,)}, own_shard_robots=1)
    h.act("a", 0)
    h.act("a", 1)
    h.sent.clear()
    h.handle(Left("b"))
    assert h.sent == [("a", 2)] and h.clock.tick == 2  # a stepped ticks 0 and 1


def test_the_clock_says_when_every_member_has_finished():
    h = Harness("isolated", {"a": (0,), "b": (1,)}, own_shard_robots=1)
    h.act("a", 0, done=True)
    assert not h.clock.all_finished  # b still steps
    h.act("b", 0, done=True)
    assert h.clock.all_finished
    h.handle(Left("a"))  # a finished member leaves: the others are still all finished
    assert h.clock.all_finished
    h.handle(Joined("c", (2,)))  # a newcomer has its evaluations to do
    assert not h.clock.all_finished
    h.handle(Left("c"))
    assert h.clock.all_finished
    h.handle(Left("b"))
    assert not h.clock.all_finished  # nobody left to have finished


def test_an_agent_has_finished_only_when_every_one_of_its_robots_is_done():
    # the clock looks at an act's last robot before it reduces them all
    h = Harness("shared", {"a": (0, 1), "b": (2,)})
    h.act("a", 0, done=[True, False])
    h.act("b", 0)
    assert not h.member("a").finished
    h.act("a", 1, done=[False, True])
    h.act("b", 1)
    assert not h.member("a").finished
    h.act("a", 2, done=[True, True])
    assert h.member("a").finished and not h.clock.all_finished


def test_every_agent_of_a_pool_senses_its_own_robots_wherever_its_slots_are():
    # a pool's slots, freed by an agent that left and taken by the next: consecutive ones
    # are read as a slice of the loop's arrays, the others gathered
    senses = {}
    shards = Shards(
        World("hard", mode="isolated"), RunConfig(evaluations=3, steps=STEPS),
        goal_radius_units=20.0, hold_commands=False, send_position=True,
        on_sense=lambda agent, sense: senses.update({agent: sense}), on_ended=lambda e: None,
    )  # fmt: skip
    clock = Clock(arena_mode="isolated", own_shard_robots=8, now=0.0)
    for event in (Joined("a", (0, 1)), Joined("b", (2, 3)), Left("a"), Joined("c", (4, 5, 6))):
        shards.carry_out(clock.handle(event, 0.0))
    b, c = shards.hosted["b"], shards.hosted["c"]
    assert b.rows == slice(2, 4) and list(c.slots) == [0, 1, 4] and c.rows is None
    rng = np.random.default_rng(3)
    for tick in range(5):
        for agent in ("b", "c"):
            k = len(shards.hosted[agent].robot_ids)
            act = Act(tick, shards.hosted[agent].robot_ids, rng.uniform(-1, 1, (k, 2)),
                      np.zeros(k, np.int64), np.full(k, tick, np.int64),
                      np.zeros(k, bool))  # fmt: skip
            shards.carry_out(clock.handle(ActIn(agent, act), 0.0))
        loop = shards.loops[b.shard]
        for agent, h in (("b", b), ("c", c)):
            sense = senses[agent]
            assert sense.tick == tick + 1 and sense.robot_ids == h.robot_ids
            np.testing.assert_array_equal(sense.readings, loop.readings[h.slots])
            np.testing.assert_array_equal(sense.translation_units, loop.trans[h.slots])
            np.testing.assert_array_equal(sense.rotation_deg, loop.rot[h.slots])
            np.testing.assert_array_equal(sense.xy, loop.stepped_xy[h.slots])
    assert np.ptp(senses["b"].xy[:, 0]) > 0  # the robots moved, each its own way


def test_a_second_act_for_one_step_or_an_act_of_another_tick_is_dropped():
    h = Harness("shared", {"a": (0,), "b": (1,)})
    h.act("a", 0, command=(1.0, 0.0))
    h.act("a", 0, command=(-1.0, 0.0))  # a duplicate before the shard steps: not taken
    h.act("a", 7)
    h.act("b", 0)
    assert h.clock.drops.counts == {"duplicate-act": 1, "stale-act": 1}
    assert h.loop_of("a").trans[h.shards.hosted["a"].slots][0] == pytest.approx(1.0)


def test_evaluation_ends_are_traced_with_the_tick_of_their_last_step():
    h = Harness("isolated", {"a": (0,), "b": (1,)}, own_shard_robots=1)
    for t in range(STEPS):
        h.act("a", t, step=t)
        assert len(h.traced) == (t == STEPS - 1)  # a's evaluation ends before b steps
        h.act("b", t, step=t)
    got = sorted((e.robot_id, e.evaluation, e.tick) for e in h.traced)
    assert got == [(0, 0, STEPS - 1), (1, 0, STEPS - 1)]
    start = h.shards.world.arena.start_xy
    for agent in "ab":  # protocol paper: back at the start for the next one
        assert np.allclose(h.xy(agent), start)


def test_an_evaluation_whose_last_act_came_too_late_still_ends_once():
    h = Harness("isolated", {"a": (0,), "b": (1,)}, act_timeout_s=0.5, own_shard_robots=1)
    for t in range(STEPS - 1):
        h.now += 0.001
        h.act("a", t, step=t)
        h.now += 0.001
        h.act("b", t, step=t)
    a, b = h.member("a"), h.member("b")
    assert a.deadline < b.deadline
    h.sent.clear()
    h.timer(a.deadline)  # a misses the act of its evaluation's last step, and is probed
    assert not a.in_barrier
    (probe,) = [t for who, t in h.sent if who == "a"]
    assert probe > STEPS - 1
    h.act("b", STEPS - 1, step=STEPS - 1)
    h.act("a", STEPS - 1, step=STEPS - 1)  # late: not taken
    assert [(e.robot_id, e.evaluation) for e in h.traced] == [(1, 0)]
    h.act("a", probe, step=0, evaluation=1)  # the agent went on to evaluation 1
    assert a.in_barrier
    tick = a.sent_tick
    h.act("a", tick, step=1, evaluation=1)
    h.act("b", b.sent_tick, step=0, evaluation=1)  # the barrier passes `tick`
    assert h.clock.shards[a.shard].tick == tick + 1
    assert [(e.robot_id, e.evaluation, e.tick) for e in h.traced][1:] == [(0, 0, tick)]
    h.act("a", tick + 1, step=2, evaluation=1)
    h.act("b", b.sent_tick, step=1, evaluation=1)
    assert h.clock.shards[a.shard].tick == tick + 2 and len(h.traced) == 2


def test_ticks_pass_only_when_every_stepping_shard_stepped_them():
    """What a snapshot relies on: when tick t is passed, every shard's last step is t (the
    shard that runs ahead steps t + 1 only after)."""
    h = Harness("isolated", {"a": (0,), "b": (1,)}, own_shard_robots=1)
    a_shard, b_shard = h.member("a").shard, h.member("b").shard
    h.act("a", 0)
    for t in range(5):  # a's act of t + 1 is in when b's of t comes: a steps right after b
        h.act("a", t + 1)
        h.act("b", t)
    last: dict[int, int] = {}
    passed = []
    for c in h.log:
        if isinstance(c, Step):
            last[c.shard] = c.tick
        elif type(c).__name__ == "Ticked":
            assert last == {a_shard: c.tick, b_shard: c.tick}
            passed.append(c.tick)
    assert passed == list(range(5)) and last == {a_shard: 5, b_shard: 4}


def test_robots_that_join_before_the_start_enter_in_robot_id_order():
    h = Harness("shared", {}, start_robots=3)
    for agent, robots in (("c", (2,)), ("a", (0,)), ("b", (1,))):
        h.handle(Joined(agent, robots))
        assert (h.clock.started, h.sent) == (agent == "b", [] if agent != "b" else h.sent)
    assert [h.shards.hosted[x].slots[0] for x in "abc"] == [0, 1, 2]
    assert sorted(h.sent) == [("a", 0), ("b", 0), ("c", 0)]


def test_a_start_that_waits_too_long_goes_on_with_the_robots_there():
    h = Harness("isolated", {"a": (0,)}, start_robots=2, start_timeout_s=5.0)
    h.timer(4.9)
    assert h.sent == [] and not h.clock.started
    h.timer(5.0)
    assert h.sent == [("a", 0)] and h.clock.started


def test_a_token_for_a_robot_another_agent_hosts_is_dropped():
    h = Harness("shared", {"a": (0,)})
    h.handle(Joined("b", (0,)))
    assert h.clock.drops.counts == {"robot-taken": 1} and "b" not in h.clock.members


def test_the_realtime_clock_sends_every_tick_and_steps_a_period_later():
    h = Harness("shared", {"a": (0,)}, clock="realtime", rate_hz=10.0)
    h.timer(0.0)
    assert h.sent == [("a", 0)] and h.steps == []
    h.act("a", 0, command=(1.0, 0.0))
    h.act("a", 0, command=(0.5, 0.0))  # the latest command wins
    h.timer(0.05)
    assert h.steps == []
    h.timer(0.1)
    assert h.steps == [(0, 0)] and h.sent[-1] == ("a", 1)
    assert h.loop_of("a").trans[0] == pytest.approx(0.5)
    h.timer(0.2)  # no act since: the robot keeps its command
    assert h.loop_of("a").trans[0] == pytest.approx(0.5) and h.ticked == [0, 1]


# -- the lockstep invariants, under random event orders -----------------------------------------
@st.composite
def scenarios(draw):
    agents = draw(st.integers(2, 4))
    sizes = draw(st.lists(st.integers(1, 3), min_size=agents, max_size=agents))
    mode = draw(st.sampled_from(["isolated", "shared"]))
    own = draw(st.integers(1, 3))
    moves = draw(
        st.lists(
            st.tuples(st.sampled_from(["act", "late", "dup", "timer", "leave", "join"]),
                      st.integers(0, agents - 1)),
            min_size=20, max_size=120,
        )
    )  # fmt: skip
    return agents, sizes, mode, own, moves


# found by this test: a lagging shard rejoined at its own old tick while no shard stepped,
# and the barrier went back in time (the world's ticks 11 to 14 passed twice)
REJOIN_BEHIND = (
    3,
    [3, 1, 3],
    "isolated",
    2,
    [
        ("act", 0),
        ("act", 0),
        ("act", 0),
        ("act", 0),
        ("act", 0),
        ("leave", 0),
        ("late", 2),
        ("timer", 1),
        ("leave", 2),
        ("dup", 0),
        ("timer", 2),
        ("act", 2),
        ("join", 2),
        ("join", 0),
        ("act", 1),
        ("dup", 1),
        ("timer", 2),
        ("act", 1),
        ("dup", 1),
        ("late", 1),
        ("act", 2),
        ("join", 0),
        ("leave", 2),
        ("leave", 2),
        ("act", 1),
        ("dup", 1),
        ("late", 1),
        ("join", 1),
        ("join", 0),
        ("act", 1),
        ("join", 2),
        ("join", 0),
        ("dup", 1),
        ("late", 2),
        ("join", 0),
        ("dup", 0),
        ("timer", 2),
        ("dup", 2),
        ("act", 2),
        ("late", 0),
        ("act", 1),
        ("act", 1),
        ("late", 2),
        ("join", 1),
        ("leave", 1),
        ("act", 0),
        ("dup", 1),
        ("act", 1),
        ("leave", 1),
        ("act", 1),
        ("join", 0),
        ("timer", 1),
        ("act", 0),
        ("dup", 0),
        ("timer", 0),
        ("late", 0),
        ("leave", 1),
        ("join", 0),
        ("timer", 1),
        ("late", 2),
        ("act", 0),
        ("join", 1),
        ("dup", 0),
        ("leave", 0),
        ("late", 0),
        ("dup", 1),
        ("leave", 1),
        ("late", 0),
        ("dup", 2),
        ("late", 2),
        ("join", 1),
        ("leave", 2),
        ("timer", 0),
        ("leave", 1),
        ("timer", 0),
        ("join", 0),
        ("leave", 0),
        ("dup", 2),
        ("leave", 1),
    ],
)


# found by CI: every member out of the barrier, both back at later ticks, then an agent of
# its own shard restarts while the others are away: the new shard started at the world's tick,
# which had stayed at 0, three ticks behind the pool shard
ALL_OUT_THEN_A_NEW_SHARD = (
    2, [1, 2], "isolated", 2,
    [("timer", 0), ("act", 0), ("act", 1), *[("act", 0)] * 14, ("leave", 0), ("join", 1),
     ("join", 0)],
)  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(scenarios())
@example(REJOIN_BEHIND)
@example(ALL_OUT_THEN_A_NEW_SHARD)
def test_random_event_orders_keep_the_lockstep_invariants(scenario):
    """Read off the command stream: never two acts taken for one robot's step (of one
    placement); every act taken is stepped, at its own tick, before its agent's next act is
    taken (no step skipped, none repeated); a shard steps its ticks in order; the world's
    ticks pass in order, each once; and no shard that waits for acts has stepped more than
    one tick ahead of the barrier (a shard may wait further ahead after a probe, but it steps
    only at the barrier's tick)."""
    n, sizes, mode, own, moves = scenario
    firsts = np.cumsum([0, *sizes])
    plan = {f"g{i}": tuple(range(firsts[i], firsts[i + 1])) for i in range(n)}
    h = Harness(mode, plan, own_shard_robots=own, act_timeout_s=0.3)
    shard_of = {a: h.member(a).shard for a in plan}
    taken: set[tuple[str, int]] = set()
    unstepped: dict[str, int] = {}  # agent -> tick of its taken act not stepped yet
    last_step: dict[int, int] = {}
    passed: list[int] = []

    def check(commands):
        for c in commands:
            name = type(c).__name__
            if name == "Place":
                shard_of[c.agent_id] = c.shard
                taken.difference_update({k for k in taken if k[0] == c.agent_id})
            elif name == "Remove":
                unstepped.pop(c.agent_id, None)
            elif name == "Take":
                key = (c.agent_id, c.act.tick)
                assert key not in taken, f"two acts taken for {key}"
                assert c.agent_id not in unstepped, f"{c.agent_id}'s act of {unstepped} skipped"
                taken.add(key)
                unstepped[c.agent_id] = c.act.tick
            elif name == "Ticked":
                assert not passed or c.tick > passed[-1], f"tick {c.tick} after {passed[-1]}"
                passed.append(c.tick)
            elif name == "Step":
                assert c.tick > last_step.get(c.shard, -1)
                last_step[c.shard] = c.tick
                for agent, tick in list(unstepped.items()):
                    if shard_of[agent] == c.shard:
                        assert tick == c.tick, f"{agent}'s act of {tick} stepped at {c.tick}"
                        del unstepped[agent]
        clock = h.clock
        barrier = clock._barrier_tick()
        for s in clock._stepping:
            if last_step.get(s) == clock.shards[s].tick - 1:  # where its last step took it
                assert clock.shards[s].tick <= barrier + 1

    for move, i in moves:
        agent = f"g{i}"
        if move == "join":
            check(h.handle(Joined(agent, plan[agent])))
            continue
        m = h.clock.members.get(agent)
        if move == "leave":
            check(h.handle(Left(agent)))
        elif move == "timer":
            check(h.timer(h.now + 0.35))
        elif m is not None:
            tick = {"act": m.sent_tick, "dup": m.sent_tick, "late": m.sent_tick - 1}[move]
            check(h.act(agent, tick))
            if move == "dup":
                check(h.act(agent, tick))
