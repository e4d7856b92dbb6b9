"""A shard ends each evaluation once, when its agent's acts say it ended, whichever clock
steps it: one act per step (lockstep), or acts that replace each other between steps
(realtime, an agent answering a backlog of senses in a burst)."""

import numpy as np

from swarm_protocol.messages import Act
from world_server.shard import Shard
from world_server.world import World

STEPS = 20


def shard_with(robots=(0,)):
    shard = Shard(World("hard", mode="isolated"), goal_radius_units=20.0)
    return shard, shard.add(robots)


def act(robots, evaluation, step, *, done=False):
    k = len(robots)
    return Act(
        0,
        robots,
        np.tile([1.0, 0.5], (k, 1)),
        np.full(k, evaluation, np.int64),
        np.full(k, step, np.int64),
        np.full(k, done),
    )


def ends(shard, *, reset_ends=False):
    return [
        (e.robot_id, e.evaluation, e.tick) for e in shard.step(steps=STEPS, reset_ends=reset_ends)
    ]


def test_one_act_per_step_ends_each_evaluation_at_its_last_step_once():
    shard, index = shard_with((0, 1))
    got = []
    for e in range(2):
        for t in range(STEPS):
            shard.take_act(index, act((0, 1), e, t))
            got += ends(shard)
    shard.take_act(index, act((0, 1), 2, 0, done=True))
    got += ends(shard)
    last = 2 * STEPS - 1
    assert got == [(0, 0, STEPS - 1), (1, 0, STEPS - 1), (0, 1, last), (1, 1, last)]


def test_a_last_act_replaced_before_a_step_still_ends_its_evaluation_at_the_next_step():
    shard, index = shard_with()
    for t in range(STEPS - 1):
        shard.take_act(index, act((0,), 0, t))
        assert ends(shard) == []
    shard.take_act(index, act((0,), 0, STEPS - 1))  # two acts in before the step:
    shard.take_act(index, act((0,), 1, 0))  # the last of evaluation 0 is replaced
    assert ends(shard) == [(0, 0, STEPS - 1)]
    for t in range(1, STEPS):  # evaluation 1 goes on (its act of step 0 was stepped with
        shard.take_act(index, act((0,), 1, t))  # tick STEPS - 1) and ends as usual, once
        assert ends(shard) == ([(0, 1, 2 * STEPS - 2)] if t == STEPS - 1 else [])


def test_a_burst_over_whole_evaluations_ends_each_of_them_in_order():
    shard, index = shard_with()
    shard.take_act(index, act((0,), 0, 3))
    assert ends(shard) == []
    shard.take_act(index, act((0,), 2, 5))  # evaluations 0 and 1 passed between two steps
    assert ends(shard) == [(0, 0, 1), (0, 1, 1)]
    assert ends(shard) == []  # ended once


def test_the_done_act_replacing_the_last_step_still_ends_the_last_evaluation():
    shard, index = shard_with()
    shard.take_act(index, act((0,), 1, STEPS - 1))
    shard.take_act(index, act((0,), 2, 0, done=True))
    assert ends(shard) == [(0, 1, 0)]


def test_ends_due_reset_the_robot_under_protocol_paper():
    shard, index = shard_with()
    start = shard.world.xy[index].copy()
    shard.take_act(index, act((0,), 0, 1))
    ends(shard)
    assert not np.allclose(shard.world.xy[index], start)
    shard.take_act(index, act((0,), 1, 0))
    assert ends(shard, reset_ends=True) == [(0, 0, 1)]
    assert np.allclose(shard.world.xy[index], start)


def test_a_robot_placed_again_does_not_end_the_evaluations_of_its_last_placement():
    shard, index = shard_with()
    shard.take_act(index, act((0,), 0, 5))
    shard.take_act(index, act((0,), 1, 0))  # an end is due ...
    shard.remove(index)  # ... when the agent leaves
    index = shard.add((0,))
    shard.take_act(index, act((0,), 3, 4))  # it resumed at evaluation 3 elsewhere
    assert ends(shard) == []
