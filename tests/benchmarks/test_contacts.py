"""The compiled-contacts measurement (`benchmarks.contacts`) stands for pymunk's contact model:
what benchmarks.md reports of it holds."""

import numpy as np

from benchmarks.contacts import fidelity, patched
from world_server.physics import Physics
from world_server.world import World


def test_one_step_from_the_same_positions_stays_within_pymunks_resolution():
    got = fidelity(8, 1500)
    assert got["robot_steps_touching"] > 1000  # the walls were met, corners too
    assert got["worst_units"] < 1e-9  # pymunk's coordinates resolve 2**-32 units


def _run(robots=6, steps=200, seed=3):
    """Robots at full speed, turning (along walls, into corners), reset midway: the positions
    before and after the reset. Robot 1 is removed and added again before the first step, so
    pymunk's body order is not the robots' (a reset keeps the order)."""
    world = World("hard", mode="isolated")
    for _ in range(robots):
        world.add_robot()
    world.remove_robot(1)
    world.add_robot(index=1)
    rng = np.random.default_rng(seed)
    seen = []
    for half in range(2):
        turns = rng.uniform(-15, 15, (steps, robots))
        for turn in turns:
            world.step(np.stack([np.full(robots, 1e9), turn], -1))
        seen.append(world.xy.copy())
        if half == 0:
            world.reset([1, 4])
    return world, seen


def test_a_patched_world_moves_as_pymunk_moves_it_and_the_patch_goes_away():
    advance, place, ready = Physics.advance, Physics.place, Physics.ready
    _, reference = _run()
    with patched():
        world, seen = _run()
        bodies = world.physics.positions()
    assert (Physics.advance, Physics.place, Physics.ready) == (advance, place, ready)
    assert not np.array_equal(world.physics.order_array, np.arange(6))  # robot 1 came last
    assert np.abs(bodies - seen[1]).max() > 1.0  # pymunk's bodies did not move with them
    for got, want in zip(seen, reference, strict=True):
        assert np.abs(got - want).max() < 1e-6  # as pymunk moves them, to its rounding
