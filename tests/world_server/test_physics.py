"""Robots never leave the maze; isolated robots are bit-for-bit independent of each other."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from world_server.arena import load_arena
from world_server.world import World

R = 8.0
SLOP = 0.01
# Worst overlap for a step: a robot pushed across an acute corner, or shoved into a wall by
# another robot in a shared arena. Measured over seeds 0-9 of _full_speed_commands in both
# mazes, 6 robots x 2500 steps: 0.066 isolated, 0.112 shared (0.49 with one position
# correction fewer in either mode).
TOLERANCE = {"isolated": 0.1, "shared": 0.5}
ROBOT_TOLERANCE = 0.5  # worst overlap of two robots shoving each other against a wall


def _wall_overlap(arena, xy):
    """How far each disc (M, 2) reaches past the nearest wall (positive = overlapping)."""
    a, b = arena.walls[:, :2], arena.walls[:, 2:]
    e = b - a
    rel = xy[:, None, :] - a[None]
    t = np.clip(np.einsum("mwk,wk->mw", rel, e) / np.einsum("wk,wk->w", e, e), 0, 1)
    gap = np.linalg.norm(rel - t[..., None] * e[None], axis=-1).min(axis=1)
    return R - gap


def _drive(world, commands):
    traj = []
    for cmd in commands:
        traj.append(world.step(cmd).xy.copy())
    return np.array(traj)


def _full_speed_commands(rng, steps, n):
    """Full-speed commands that switch every few dozen steps: bangs into corners included."""
    cmd = np.zeros((steps, n, 2))
    switch = rng.integers(10, 80)
    for s in range(0, steps, switch):
        cmd[s : s + switch, :, 0] = rng.choice([-1.0, 1.0], size=n)
        cmd[s : s + switch, :, 1] = rng.choice([-20.0, 0.0, 20.0], size=n)
    return cmd


@settings(max_examples=6, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    arena_name=st.sampled_from(["medium", "hard"]),
    mode=st.sampled_from(["isolated", "shared"]),
)
def test_robots_never_leave_the_arena_or_cross_a_wall(seed, arena_name, mode):
    rng = np.random.default_rng(seed)
    world = World(arena_name, mode=mode)
    n = 6
    world.add_robots(n)
    traj = _drive(world, _full_speed_commands(rng, 2500, n)).reshape(-1, 2)
    arena = world.arena
    assert arena.contains(traj).all()
    assert _wall_overlap(arena, traj).max() <= TOLERANCE[mode]
    if mode == "shared":
        final = world.xy
        gaps = np.linalg.norm(final[:, None] - final[None], axis=-1) + np.eye(n) * 1e9
        assert gaps.min() >= 2 * R - ROBOT_TOLERANCE


def test_a_robot_stuck_in_a_corner_at_full_speed_stays_in():
    world = World("hard", mode="isolated")
    world.add_robot()
    # drive straight into the start chamber's wall for a long time
    traj = _drive(world, np.tile([[[1.0, 0.0]]], (600, 1, 1)))
    world.reset()
    turned = _drive(world, np.tile([[[1.0, 20.0]]], (30, 1, 1)))
    more = _drive(world, np.tile([[[1.0, 0.0]]], (800, 1, 1)))
    allxy = np.concatenate([traj, turned, more]).reshape(-1, 2)
    assert world.arena.contains(allxy).all()
    assert _wall_overlap(world.arena, allxy).max() <= TOLERANCE["isolated"]


def test_driving_into_a_wall_achieves_no_translation():
    world = World("hard", mode="isolated")
    world.add_robot()
    res = None
    for _ in range(400):  # the start chamber is less than 200 units wide
        res = world.step(np.array([[1.0, 0.0]]))
    assert abs(res.translation_units[0]) < 1e-2  # the wall ahead is not quite square
    assert res.rotation_deg[0] == 0.0
    free = World("hard", mode="isolated")
    free.add_robot()
    res = free.step(np.array([[0.7, 12.5]]))
    assert res.translation_units[0] == pytest.approx(0.7, abs=1e-9)
    assert res.rotation_deg[0] == 12.5


def test_commands_are_clipped_and_non_finite_commands_do_nothing():
    world = World("hard", mode="isolated")
    world.add_robots(3)
    res = world.step(np.array([[5.0, 90.0], [np.nan, 10.0], [0.5, np.inf]]))
    assert res.translation_units[0] == pytest.approx(1.0)
    assert res.rotation_deg.tolist() == [20.0, 10.0, 0.0]
    assert res.translation_units[1] == 0.0
    assert res.translation_units[2] == pytest.approx(0.5)


def test_isolated_robot_is_bit_identical_alone_or_among_a_thousand():
    rng = np.random.default_rng(11)
    steps = 300
    cmds = _full_speed_commands(rng, steps, 1)[:, 0]  # the watched robot's commands
    alone = World("hard", mode="isolated")
    alone.add_robot()
    ref = _drive(alone, cmds[:, None, :])[:, 0]
    for n, slot in ((1000, 0), (1000, 737), (7, 3)):
        crowd = World("hard", mode="isolated")
        crowd.add_robots(n)
        others = rng.uniform(-1, 1, size=(steps, n, 2)) * [1.0, 20.0]
        others[:, slot] = cmds
        got = _drive(crowd, others)[:, slot]
        assert np.array_equal(got, ref), f"robot in slot {slot} of {n} diverged"
    assert _wall_overlap(alone.arena, ref).max() > -1.0  # it did bang into walls


def test_removing_other_robots_does_not_disturb_an_isolated_robot():
    rng = np.random.default_rng(5)
    cmds = _full_speed_commands(rng, 400, 1)[:, 0]
    alone = World("medium", mode="isolated")
    alone.add_robot()
    ref = _drive(alone, cmds[:, None, :])[:, 0]
    world = World("medium", mode="isolated")
    world.add_robots(5)
    traj = []
    for t, cmd in enumerate(cmds):
        if t == 100:
            world.remove_robot(0)
            world.remove_robot(3)
        if t == 200:
            world.add_robot()  # reuses a freed index and arena copy
        full = np.zeros((world.capacity, 2))
        full[2] = cmd
        traj.append(world.step(full).xy[2].copy())
    assert np.array_equal(np.array(traj), ref)


def test_reset_robot_moves_exactly_like_a_fresh_one():
    rng = np.random.default_rng(3)
    cmds = _full_speed_commands(rng, 300, 1)
    fresh = World("hard", mode="isolated")
    fresh.add_robot()
    ref = _drive(fresh, cmds)
    used = World("hard", mode="isolated")
    used.add_robot()
    _drive(used, _full_speed_commands(rng, 500, 1))
    used.reset()
    assert np.array_equal(used.xy[0], fresh.arena.start_xy)
    assert np.array_equal(_drive(used, cmds), ref)


def _switching_commands(rng, steps, n):
    """Full-speed commands, each robot's switching together every 5-40 steps."""
    cmd = np.zeros((steps, n, 2))
    s = 0
    while s < steps:
        switch = rng.integers(5, 40)
        cmd[s : s + switch, :, 0] = rng.choice([-1.0, 1.0], size=n)
        cmd[s : s + switch, :, 1] = rng.choice([-20.0, 0.0, 20.0], size=n)
        s += switch
    return cmd


@pytest.mark.parametrize("seed", [15, 29])
def test_robots_reset_after_banging_into_corners_move_exactly_like_fresh_ones(seed):
    """Ten robots of an isolated arena (parking on) driven 300 steps, then reset, move as ten
    robots just added. These two seeds leave a robot whose last step ended in a corner with
    the solver's position correction in its body (`Physics.place` clears it): found among
    40 seeds x 10 robots, the only two whose next steps differ when it is not cleared."""
    rng = np.random.default_rng(seed)
    used = World("hard", mode="isolated")
    used.add_robots(10)
    for cmd in _switching_commands(rng, 300, 10):
        used.step(cmd)
    used.reset()
    after = _switching_commands(rng, 80, 10)
    fresh = World("hard", mode="isolated")
    fresh.add_robots(10)
    assert np.array_equal(_drive(used, after).view(np.uint64), _drive(fresh, after).view(np.uint64))


def test_same_commands_same_trajectories_in_both_modes():
    for mode in ("isolated", "shared"):
        rng = np.random.default_rng(9)
        cmds = _full_speed_commands(rng, 500, 5)
        runs = []
        for _ in range(2):
            world = World("medium", mode=mode)
            world.add_robots(5)
            runs.append(_drive(world, cmds))
        assert np.array_equal(runs[0], runs[1])


def test_shared_robots_start_apart_and_block_each_other():
    world = World("hard", mode="shared")
    world.add_robots(12)
    xy = world.xy
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(12) * 1e9
    assert gaps.min() >= 2 * R
    assert np.array_equal(xy[0], world.arena.start_xy)
    # two robots driven head-on stop at contact instead of passing through
    duel = World(load_arena("medium"), mode="shared")
    duel.add_robots(2)
    duel.physics.place([0, 1], np.array([[100.0, 30.0], [140.0, 30.0]]))
    duel.xy[:] = [[100.0, 30.0], [140.0, 30.0]]
    duel._set_heading(np.array([0, 1]), np.array([0.0, np.pi]))
    for _ in range(60):
        res = duel.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert res.xy[0, 0] < res.xy[1, 0]
    assert np.linalg.norm(res.xy[0] - res.xy[1]) >= 2 * R - SLOP - 1e-6


def test_a_step_result_is_not_changed_by_a_later_reset():
    world = World("hard", mode="isolated")
    world.add_robots(2)
    for _ in range(30):
        res = world.step(np.array([[1.0, 5.0], [1.0, -5.0]]))
    before = res.xy.copy(), res.heading_rad.copy()
    world.reset([0])
    assert np.array_equal(res.xy, before[0]) and np.array_equal(res.heading_rad, before[1])
    assert np.array_equal(world.xy[0], world.arena.start_xy)


def test_adding_a_thousand_robots_rebuilds_the_hash_and_native_order_only_a_few_times(
    monkeypatch,
):
    """Each rebuild re-adds every wall of every copy, so adding N isolated robots one by one
    must not rebuild per robot (that made 1024 runs take 20 s to set up)."""
    from world_server.physics import Physics

    calls = {"hash": 0, "order": 0}
    hash_, order = Physics._rebuild_hash, Physics._reorder

    def counting(name, fn):
        def wrapped(self, *args):
            calls[name] += 1
            return fn(self, *args)

        return wrapped

    monkeypatch.setattr(Physics, "_rebuild_hash", counting("hash", hash_))
    monkeypatch.setattr(Physics, "_reorder", counting("order", order))
    world = World("hard")
    world.add_robots(1000)
    world.step(np.zeros((1000, 2)))
    assert calls["hash"] <= 8  # geometric growth: log2(1000 / 15) + 1
    assert calls["order"] == 1  # once, when the robots are first stepped
    assert world.active.all() and len(world.xy) == 1000


@pytest.mark.parametrize("mode", ["isolated", "shared"])
def test_the_compiled_step_moves_robots_as_pymunks_own_api_does(mode):
    """`Physics.advance` calls chipmunk's functions from a kernel, by address. A copy of the
    same robots stepped through pymunk's public API (a body's velocity and position, one
    `Space.step` per pymunk step) ends every step at the same positions, bit for bit: with
    robots added and removed in between (the native order and pymunk's buffers rebuilt, the
    first step after each change pymunk's own)."""
    from world_server.physics import Physics
    from world_server.world import start_layout

    arena = load_arena("hard")
    fast, ref = (Physics(arena, R, mode=mode) for _ in range(2))
    cfg = fast.config
    steps = 1 + (cfg.settle_steps_isolated if mode == "isolated" else cfg.settle_steps_shared)
    rng = np.random.default_rng(3)
    spots = start_layout(arena, R)  # apart from each other: a shared arena's robots touch
    for p in (fast, ref):
        p.add_robot(tuple(spots[0]))
    hit_wall = False
    for t in range(240):
        if t in (40, 41, 120):  # one robot, then many
            for p in (fast, ref):
                for xy in spots[p.capacity : p.capacity + (1 if t == 40 else 24)]:
                    p.add_robot(tuple(xy))
        if t == 80:
            for p in (fast, ref):
                p.remove_robot(1)
        velocity = rng.uniform(-1, 1, size=(fast.capacity, 2))
        got = fast.step(velocity)
        for i, body in enumerate(ref._bodies):
            if body is not None:
                body.velocity = tuple(velocity[i])
        for _ in range(steps):
            ref.space.step(1.0)
        want = np.full((ref.capacity, 2), np.nan)
        for i, body in enumerate(ref._bodies):
            if body is not None:
                want[i] = np.array(body.position) - ref.offsets[i]
        assert np.array_equal(got, want, equal_nan=True), f"step {t}"
        hit_wall |= bool(_wall_overlap(arena, got[np.isfinite(got[:, 0])]).max() > -0.5)
    assert fast.capacity > 20 and hit_wall


def test_a_reset_keeps_the_robots_body_and_disc_and_the_spaces_objects():
    """A reset puts a robot's own body and disc back at the start (`Physics.place`): after
    20 resets the space holds the same bodies and shapes, no more, and pymunk holds no
    removed shape waiting for release."""
    world = World("hard")
    world.add_robots(3)
    space = world.physics.space
    bodies, shapes = set(space.bodies), set(space.shapes)
    (disc,) = world.physics._bodies[1].shapes
    for _ in range(20):
        world.reset([1])
        for _ in range(3):
            world.step(np.array([[1.0, 5.0]] * 3))
    assert set(space.bodies) == bodies and set(space.shapes) == shapes
    assert world.physics._bodies[1].shapes == {disc}
    assert not space._removed_shapes


def _pressed_then(mode: str, *, placed: bool, extra: int) -> np.ndarray:
    """Robot 0 of a Physics in the medium maze, its disc a unit into the bottom wall at p:
    with `placed`, first pressed into that wall for 20 steps (contacts cached, the solver's
    position correction in its body), then placed at p again; else just added at p. Then
    the same 120 steps of velocities: pressed, sliding along the wall, leaving it. `extra`
    robots stand at the start (in an isolated arena, 9 of them make it park). Robot 0's
    positions, step by step."""
    from world_server.physics import Physics

    arena = load_arena("medium")
    # the bottom wall, (8, 5) to (293, 7.007), at x = 170, away from the walls that meet it
    (bottom,) = [w for w in arena.walls if w[0] == 8.0 and w[1] == 5.0]
    wall_y = bottom[1] + (170.0 - bottom[0]) / (bottom[2] - bottom[0]) * (bottom[3] - bottom[1])
    p = np.array([170.0, wall_y + R - 1.0])
    phys = Physics(arena, R, mode=mode)
    phys.add_robot(tuple(p))
    for _ in range(extra):
        phys.add_robot(arena.start_xy)
    velocity = np.zeros((1 + extra, 2))
    if placed:
        velocity[0] = (0.0, -1.0)
        for _ in range(20):
            pressed = phys.step(velocity)[0]
        assert pressed[1] < wall_y + R + 1e-3  # it is in contact with the wall
        phys.place([0], p[None])
    out = []
    for t in range(120):
        velocity[0] = (0.0, -1.0) if t < 40 else (-1.0, -0.5) if t < 80 else (-0.5, 1.0)
        out.append(phys.step(velocity)[0].copy())
    return np.array(out)


@pytest.mark.parametrize(("mode", "extra"), [("isolated", 0), ("isolated", 9), ("shared", 0)])
def test_a_robot_placed_while_pressed_into_a_wall_moves_as_one_just_added_there(mode, extra):
    """What the wall left in a robot does not survive its placement, bit for bit, with
    parking on (9 robots more) and off. (A position correction left by a corner is the corner
    test's above; no case found here or in 800 robots placed in contact makes a cached
    contact show, though `place` drops those too.)"""
    placed = _pressed_then(mode, placed=True, extra=extra)
    added = _pressed_then(mode, placed=False, extra=extra)
    assert np.array_equal(placed.view(np.uint64), added.view(np.uint64))


def _glancing_drive(contact, mode="isolated", steps=300):
    """A robot driven at 30 degrees into the medium maze's outer wall (y = its bottom), for
    `steps` steps at full speed: its positions."""
    from world_server.physics import PhysicsConfig

    world = World("medium", mode=mode, physics=PhysicsConfig(contact=contact))
    world.add_robot()
    y0 = world.arena.bounds[1]
    world.place([0], np.array([[200.0, y0 + 20.0]]), np.array([-np.pi / 6]))
    return world, _drive(world, np.tile([[[1.0, 0.0]]], (steps, 1, 1)))[:, 0]


def test_stop_on_contact_undoes_a_move_into_a_wall_instead_of_sliding_along_it():
    slide_world, slide = _glancing_drive("slide")
    stop_world, stop = _glancing_drive("stop")
    # stop-on-contact: it stops at the last free position short of the wall and stays there
    first = int(np.flatnonzero(np.all(stop[1:] == stop[:-1], axis=1))[0])
    gap = R - _wall_overlap(stop_world.arena, stop)
    assert gap.min() >= R - 1e-9  # never overlapping the wall
    assert gap[first] < R + 0.5  # stopped within one step of touching it
    assert np.array_equal(stop[first:], np.broadcast_to(stop[first], stop[first:].shape))
    # pymunk's sliding contact: the robot touches the same wall and slides along it
    assert R - _wall_overlap(slide_world.arena, slide[-1:])[0] == pytest.approx(R, abs=0.05)
    assert slide[-1, 0] - stop[first, 0] > 20
    # before it touches, the two models move it the same way
    assert np.array_equal(stop[: first - 1], slide[: first - 1])


def test_stop_on_contact_lets_a_robot_turn_and_leave_the_wall():
    from world_server.physics import PhysicsConfig

    world, _ = _glancing_drive("stop", steps=100)
    held = world.xy.copy()
    res = world.step(np.array([[1.0, 20.0]]))  # still facing the wall: no move, but it turns
    assert np.array_equal(res.xy, held)
    assert res.translation_units[0] == 0.0 and res.rotation_deg[0] == 20.0
    for _ in range(10):
        res = world.step(np.array([[1.0, 20.0]]))
    assert res.xy[0, 1] > held[0, 1]  # turned away from the wall, it moves again
    assert PhysicsConfig().contact == "slide"
    with pytest.raises(ValueError, match="contact"):
        PhysicsConfig(contact="bounce")


def test_stop_on_contact_between_robots_in_a_shared_arena():
    from world_server.physics import PhysicsConfig

    duel = World(load_arena("medium"), mode="shared", physics=PhysicsConfig(contact="stop"))
    duel.add_robots(2)
    duel.place([0, 1], np.array([[100.0, 30.0], [140.0, 30.0]]), np.array([0.0, np.pi]))
    for _ in range(60):
        res = duel.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
    gap = np.linalg.norm(res.xy[0] - res.xy[1])
    assert 2 * R <= gap < 2 * R + 2.0  # each stops short of the other, not sliding past
    assert res.xy[0, 1] == 30.0 and res.xy[1, 1] == 30.0


def _parking_run(park, arena_name, seed, contact="slide", steps=1500, n=24):
    """Robots at full speed in and out of contact, some reset and one removed and re-added on
    the way: their positions each step, and how many robot-steps were parked."""
    from world_server.physics import PhysicsConfig

    world = World(arena_name, mode="isolated", physics=PhysicsConfig(contact=contact))
    world.physics.park = park
    world.add_robots(n)
    commands = _full_speed_commands(np.random.default_rng(seed), steps, n)
    commands[:, ::2, 0] *= 0.5  # half of them slower: parked with more room to spare
    traj = []
    for t, cmd in enumerate(commands):
        traj.append(world.step(cmd).xy.copy())
        if t % 400 == 399:
            world.reset(list(range(t % 3, n, 3)))
        if t == 700:
            world.remove_robot(5)
        if t == 900:
            world.add_robot(index=5)
    return np.array(traj), world.physics.parked_steps


@pytest.mark.parametrize(
    "arena_name, seed, contact", [("hard", 1, "slide"), ("medium", 2, "slide"), ("hard", 3, "stop")]
)
def test_parked_robots_move_bit_for_bit_as_robots_pymunk_steps(arena_name, seed, contact):
    """Parking (a disc out of pymunk's space while its robot cannot touch a wall) changes no
    position by one bit, through contacts, resets and robots removed and added; and it parks
    a good share of the robot-steps, so the comparison means something."""
    want, none = _parking_run(False, arena_name, seed, contact)
    got, parked = _parking_run(True, arena_name, seed, contact)
    assert none == 0
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
    moving = np.isfinite(want[:, :, 0]).sum()
    assert 0.2 < parked / moving < 0.95
    # and many robot-steps at a wall (within a unit: a stopping robot stops short of it)
    near = _wall_overlap(load_arena(arena_name), want[np.isfinite(want[:, :, 0])]) > -1.0
    assert near.mean() > 0.1


@pytest.mark.parametrize("arena_name", ["medium", "hard"])
def test_a_cells_clearance_never_exceeds_the_distance_of_its_points_to_the_walls(arena_name):
    """Every cell of the grid, at 25 points from its corner to (almost) its far corner: the
    bound that parks a robot is never more than the true distance to the nearest wall."""
    from world_server.physics import _clearance_grid

    arena = load_arena(arena_name)
    grid, (x0, y0, inv) = _clearance_grid(arena, 1.0)
    ix, iy = np.meshgrid(np.arange(grid.shape[0]), np.arange(grid.shape[1]), indexing="ij")
    for fx in (0.0, 0.25, 0.5, 0.75, 0.999):
        for fy in (0.0, 0.25, 0.5, 0.75, 0.999):
            xy = np.column_stack([x0 + (ix.ravel() + fx) / inv, y0 + (iy.ravel() + fy) / inv])
            distance = R - _wall_overlap(arena, xy)
            assert (grid.ravel() <= distance + 1e-9).all(), (fx, fy)


def test_worlds_of_one_maze_share_its_clearance_grid_and_another_maze_gets_its_own():
    """The grid is built once per maze and cell (a run of 1024 robots builds 32 Worlds): two
    isolated Worlds of the hard maze hold the same arrays, equal to a grid built afresh; the
    medium maze, and the hard maze with one wall moved, get grids of their own."""
    import dataclasses

    from world_server.physics import _build_clearance_grid

    hard, medium = load_arena("hard"), load_arena("medium")
    a, b = World(hard, mode="isolated").physics, World(hard, mode="isolated").physics
    assert a._clearance is b._clearance and a._frame is b._frame
    fresh, frame = _build_clearance_grid(hard, 1.0)
    assert np.array_equal(a._clearance, fresh) and np.array_equal(a._frame, frame)
    other = World(medium, mode="isolated").physics
    assert other._clearance.shape != a._clearance.shape or not np.array_equal(
        other._clearance, a._clearance
    )
    walls = hard.walls.copy()
    walls[0, :2] += 5.0
    moved = World(dataclasses.replace(hard, walls=walls), mode="isolated").physics
    assert moved._clearance is not a._clearance
    assert np.array_equal(
        moved._clearance, _build_clearance_grid(dataclasses.replace(hard, walls=walls), 1.0)[0]
    )
    assert not np.array_equal(moved._clearance, a._clearance)


@pytest.mark.parametrize("mode", ["isolated", "shared"])
def test_a_step_without_numbas_dispatch_is_the_dispatched_step(mode):
    """`World.step` calls its kernel's machine code directly (`compiled.direct`), its
    arguments unchecked. The same robots stepped through numba's dispatcher, which refuses a
    wrong type, end every step with the same results, bit for bit: through robots added and
    removed (the buffers `step` hands the kernel made anew) and commands into the walls."""
    arena = load_arena("hard")
    direct, dispatched = World(arena, mode=mode), World(arena, mode=mode)
    dispatched._step_direct = dispatched._step  # numba's dispatcher, with its checks
    assert direct._step_direct is not direct._step
    rng = np.random.default_rng(5)
    for w in (direct, dispatched):
        w.add_robots(1)
    for t in range(300):
        if t in (60, 61, 150):
            for w in (direct, dispatched):
                w.add_robots(1 if t == 60 else 12)
        if t == 100:
            for w in (direct, dispatched):
                w.remove_robot(1)
        n = direct.capacity
        cmd = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-20, 20, n)])
        got, want = direct.step(cmd), dispatched.step(cmd)
        for name in ("readings", "translation_units", "rotation_deg", "xy", "heading_rad"):
            a, b = getattr(got, name), getattr(want, name)
            assert np.array_equal(a, b, equal_nan=True), f"{name}, step {t}"
    assert direct.capacity > 10


def _read_only(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.flags.writeable = False
    return a


def test_commands_of_another_dtype_layout_byte_order_or_read_only_step_as_a_float64_copy():
    """The kernel takes the commands' memory unchecked (`compiled.direct`): `step` hands it
    a writable C-contiguous native float64 copy of anything else."""
    rng = np.random.default_rng(2)
    forms = {
        "float64": lambda c: c,
        "float32": lambda c: c.astype(np.float32),
        "big-endian": lambda c: c.astype(">f8"),
        "Fortran order": lambda c: np.asfortranarray(c),
        "strided": lambda c: np.repeat(c, 2, axis=1)[:, ::2],
        "flat list": lambda c: c.ravel().tolist(),
        "read-only": _read_only,
    }
    worlds = {name: World("hard") for name in forms}
    for w in worlds.values():
        w.add_robots(6)
    start = worlds["float64"].xy.copy()
    for _ in range(40):
        cmd = np.column_stack([rng.uniform(-1, 1, 6), rng.uniform(-20, 20, 6)]).astype(np.float32)
        cmd = cmd.astype(np.float64)  # exact in float32: every form carries the same numbers
        want = worlds["float64"].step(cmd).xy
        for name, form in forms.items():
            if name != "float64":
                got = worlds[name].step(form(cmd)).xy
                assert np.array_equal(got, want), name
    assert np.abs(worlds["float64"].xy - start).max() > 5  # the robots went somewhere
