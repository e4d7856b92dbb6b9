"""The world loop ends each evaluation once, when its agent's acts say it ended, whichever
clock drives it: one act per step (lockstep, the runner), or acts that replace each other
between steps (realtime, an agent answering a backlog of senses in a burst); it resets or
keeps robots by protocol, and places resumed robots exactly."""

import numpy as np
import pytest

from swarm_protocol.messages import Act
from world_server.loop import WorldLoop
from world_server.world import World

STEPS = 20


def loop_with(robots=(0,), *, protocol="embodied", mode="isolated"):
    loop = WorldLoop(
        World("hard", mode=mode), steps=STEPS, protocol=protocol, goal_radius_units=20.0
    )
    return loop, loop.add(robots)


def act(robots, evaluation, step, *, done=False, command=(1.0, 0.5), place=None):
    k = len(robots)
    return Act(
        0,
        robots,
        np.tile(command, (k, 1)),
        np.full(k, evaluation, np.int64),
        np.full(k, step, np.int64),
        np.full(k, done),
        place,
    )


def ends(loop):
    return [(e.robot_id, e.evaluation, e.tick) for e in loop.step()]


def test_one_act_per_step_ends_each_evaluation_at_its_last_step_once():
    loop, slots = loop_with((0, 1))
    got = []
    for e in range(2):
        for t in range(STEPS):
            loop.take_act(slots, act((0, 1), e, t))
            got += ends(loop)
    loop.take_act(slots, act((0, 1), 2, 0, done=True))
    got += ends(loop)
    last = 2 * STEPS - 1
    assert got == [(0, 0, STEPS - 1), (1, 0, STEPS - 1), (0, 1, last), (1, 1, last)]


def test_a_last_act_replaced_before_a_step_still_ends_its_evaluation_at_the_next_step():
    loop, slots = loop_with()
    for t in range(STEPS - 1):
        loop.take_act(slots, act((0,), 0, t))
        assert ends(loop) == []
    loop.take_act(slots, act((0,), 0, STEPS - 1))  # two acts in before the step:
    loop.take_act(slots, act((0,), 1, 0))  # the last of evaluation 0 is replaced
    assert ends(loop) == [(0, 0, STEPS - 1)]
    for t in range(1, STEPS):  # evaluation 1 goes on (its act of step 0 was stepped with
        loop.take_act(slots, act((0,), 1, t))  # tick STEPS - 1) and ends as usual, once
        assert ends(loop) == ([(0, 1, 2 * STEPS - 2)] if t == STEPS - 1 else [])


def test_a_burst_over_whole_evaluations_ends_each_of_them_in_order():
    loop, slots = loop_with()
    loop.take_act(slots, act((0,), 0, 3))
    assert ends(loop) == []
    loop.take_act(slots, act((0,), 2, 5))  # evaluations 0 and 1 passed between two steps
    assert ends(loop) == [(0, 0, 1), (0, 1, 1)]
    assert ends(loop) == []  # ended once


def test_the_done_act_replacing_the_last_step_still_ends_the_last_evaluation():
    loop, slots = loop_with()
    loop.take_act(slots, act((0,), 1, STEPS - 1))
    loop.take_act(slots, act((0,), 2, 0, done=True))
    assert ends(loop) == [(0, 1, 0)]


def test_an_act_stepped_once_does_not_end_its_evaluation_again_with_commands_held():
    loop = WorldLoop(World("hard"), steps=STEPS, protocol="paper", goal_radius_units=20.0,
                     hold_commands=True)  # fmt: skip
    slots = loop.add((0,))
    loop.take_act(slots, act((0,), 0, STEPS - 1))
    assert ends(loop) == [(0, 0, 0)]
    assert ends(loop) == [] and ends(loop) == []  # no new act: the robot keeps driving
    assert np.allclose(loop.commands[slots], [[1.0, 0.5]])


def test_ends_due_reset_the_robot_under_protocol_paper_and_not_under_embodied():
    for protocol in ("paper", "embodied"):
        loop, slots = loop_with(protocol=protocol)
        start = loop.world.xy[slots].copy()
        loop.take_act(slots, act((0,), 0, 1))
        ends(loop)
        moved = loop.world.xy[slots].copy()
        assert not np.allclose(moved, start)
        loop.take_act(slots, act((0,), 1, 0, command=(0.0, 0.0)))
        assert ends(loop) == [(0, 0, 1)]
        expected = start if protocol == "paper" else moved
        assert np.allclose(loop.world.xy[slots], expected)


def test_an_embodied_sense_carries_the_start_pose_of_the_next_evaluation_only():
    loop, slots = loop_with((0, 1))
    for t in range(STEPS):
        loop.take_act(slots, act((0, 1), 0, t))
        ended = loop.step()
        sense = loop.sense(slots, (0, 1), tick=loop.tick)
        assert (sense.start_pose is not None) == (t == STEPS - 1) and len(ended) == 2 * (
            t == STEPS - 1
        )
    pose = sense.start_pose
    assert np.array_equal(pose[:, :2], loop.world.xy[slots])
    assert np.array_equal(pose[:, 2], loop.world.heading_rad[slots])
    loop.take_act(slots, act((0, 1), 1, 0))
    loop.step()
    assert loop.sense(slots, (0, 1), tick=loop.tick).start_pose is None
    paper, pslots = loop_with(protocol="paper")
    for t in range(STEPS):
        paper.take_act(pslots, act((0,), 0, t))
        paper.step()
        assert paper.sense(pslots, (0,), tick=paper.tick).start_pose is None


def test_a_placed_robot_continues_exactly_as_the_robot_that_never_stopped():
    rng = np.random.default_rng(4)
    commands = np.column_stack([np.ones(300), rng.uniform(-8, 8, 300)])
    a, sa = loop_with()
    for t in range(150):
        a.take_act(sa, act((0,), 0, t, command=commands[t]))
        a.step()
    pose = np.array([[*a.world.xy[sa[0]], a.world.heading_rad[sa[0]]]])
    # a resumed robot: a new loop, a placement act with zero commands, then the rest
    b, sb = loop_with()
    b.take_act(sb, act((0,), 0, -1, command=(0.0, 0.0), place=pose))
    assert b.step() == []
    assert np.array_equal(b.readings[sb], a.readings[sa])
    assert np.array_equal(b.stepped_xy[sb], a.stepped_xy[sa])
    assert b.trans[sb[0]] == 0.0 and b.rot[sb[0]] == 0.0
    for t in range(150, 300):
        a.take_act(sa, act((0,), 0, t % STEPS, command=commands[t]))
        b.take_act(sb, act((0,), 0, t % STEPS, command=commands[t]))
        a.step()
        b.step()
        assert np.array_equal(a.world.xy[sa], b.world.xy[sb])
        assert np.array_equal(a.readings[sa], b.readings[sb])


def test_a_placement_starts_a_fresh_visit_record():
    loop, slots = loop_with()
    for t in range(5):
        loop.take_act(slots, act((0,), 0, t))
        loop.step()
    x, y = loop.world.arena.start_xy  # a free spot (away from the walls) it has left
    assert not np.allclose(loop.world.xy[slots], [[x, y]])
    there = np.array([[x, y, 0.0]])
    loop.take_act(slots, act((0,), 0, -1, command=(0.0, 0.0), place=there))
    loop.step()
    for t in range(STEPS):
        loop.take_act(slots, act((0,), 0, t, command=(0.0, 0.0)))
        (*_, ended) = [None, *loop.step()]
    assert ended.trace.path_units == 0.0
    assert ended.trace.end_xy == (x, y)
    cells = loop.tracker.grid.index(np.array([[x, y]]))
    assert ended.trace.fine_cells.tolist() == cells.tolist()  # only where it was placed


def test_a_robot_placed_again_does_not_end_the_evaluations_of_its_last_placement():
    loop, slots = loop_with()
    loop.take_act(slots, act((0,), 0, 5))
    loop.take_act(slots, act((0,), 1, 0))  # an end is due ...
    loop.remove(slots)  # ... when the agent leaves
    slots = loop.add((0,))
    loop.take_act(slots, act((0,), 3, 4))  # it resumed at evaluation 3 elsewhere
    assert ends(loop) == []


def test_a_bad_protocol_is_refused():
    with pytest.raises(ValueError, match="protocol"):
        WorldLoop(World("hard"), steps=5, protocol="lazy", goal_radius_units=20.0)


def test_in_a_shared_arena_a_rejoining_robot_takes_the_slot_its_id_defines():
    """pymunk's order of bodies decides how touching robots' contacts are solved: in a shared
    arena it must not depend on the order robots came back in."""
    loop, slots = loop_with((0, 1, 2), mode="shared")
    assert slots.tolist() == [0, 1, 2]
    loop.remove(np.array([0, 2]))
    assert loop.add((2,)).tolist() == [2]  # not the first free slot, 0
    assert loop.add((0,)).tolist() == [0]
    fresh = loop_with((0, 1, 2), mode="shared")[0].world
    assert np.array_equal(loop.world.xy[2], fresh.xy[2])  # its own start, as when it first came
    with pytest.raises(ValueError, match="taken"):
        loop.add((1,))  # robot 1 is there
    # control: an isolated robot takes any free slot (its run does not depend on it)
    iso, _ = loop_with((0, 1, 2))
    iso.remove(np.array([0, 2]))
    assert iso.add((2,)).tolist() == [0]
