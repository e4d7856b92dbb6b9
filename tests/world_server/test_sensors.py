"""IR rays: hand-computed readings, agreement with pymunk's own segment query, robot discs."""

import math

import numpy as np
import pymunk
import pytest

from world_server.arena import ARENAS, load_arena, parse_arena
from world_server.sensors import RayLayout, SensorConfig, WallIndex, cast_rays
from world_server.world import World

R, RANGE = 8.0, 32.0
LAYOUT = RayLayout.build(R, SensorConfig())
BOX = parse_arena(
    {
        "name": "box",
        "bounds": [0, 0, 200, 100],
        "walls": [[0, 0, 200, 0], [200, 0, 200, 100], [200, 100, 0, 100], [0, 100, 0, 0]],
        "start": {"x": 100, "y": 50},
        "goal": {"x": 150, "y": 50},
    },
    source="box",
)


def _cast(arena, xy, heading_rad, **kw):
    xy = np.atleast_2d(np.asarray(xy, float))
    h = np.atleast_1d(np.asarray(heading_rad, float))
    vec = np.stack([np.cos(h), np.sin(h)], 1)
    index = WallIndex(arena.walls, arena.bounds, R + RANGE)
    return cast_rays(xy, vec, LAYOUT, index, **kw)


def test_ray_layout_is_the_roborobo_epuck_layout():
    deg = np.degrees(np.arctan2(LAYOUT.direction[:, 1], LAYOUT.direction[:, 0]))
    assert np.allclose(np.abs(deg), [90, 45, 0, 0, 45, 90, 180, 180])
    assert np.allclose(deg[[0, 1, 4, 5]], [-90, -45, 45, 90])
    # every ray starts on the rim: cast origin + rim distance along the ray = a rim point
    rim = LAYOUT.origin + LAYOUT.rim_units[:, None] * LAYOUT.direction
    assert np.allclose(np.hypot(*rim.T), R)
    # the front pair leaves the rim left and right of the axis, 15 degrees off
    off = np.degrees(np.arctan2(rim[[2, 3], 1], rim[[2, 3], 0]))
    assert np.allclose(off, [-15, 15])


def test_readings_at_a_hand_placed_pose():
    # facing +x, 12 units (centre) from the right wall, 20 from the top wall (y = 0)
    r = _cast(BOX, [188.0, 20.0], 0.0)[0]
    front = (200 - (188 + R * math.cos(math.radians(15)))) / RANGE  # rays 2 and 3
    assert r[2] == pytest.approx(front, abs=1e-12)
    assert r[3] == pytest.approx(front, abs=1e-12)
    assert r[0] == pytest.approx((20 - R) / RANGE, abs=1e-12)  # left = -90 deg = towards y = 0
    assert r[5] == 1.0  # right: the bottom wall is 72 units away
    assert r[6] == 1.0 and r[7] == 1.0  # behind: 188 units of nothing
    # front-left at -45 deg: from the rim point, the first wall met along (1, -1)/sqrt(2)
    px, py = 188 + R * math.cos(-math.pi / 4), 20 + R * math.sin(-math.pi / 4)
    t = min((200 - px) * math.sqrt(2), py * math.sqrt(2))
    assert r[1] == pytest.approx(t / RANGE, abs=1e-12)


def test_heading_convention_y_down_clockwise():
    # heading +90 deg points along +y (down on screen): the bottom wall is in front
    r = _cast(BOX, [100.0, 80.0], math.pi / 2)[0]
    assert r[2] == pytest.approx((20 - R * math.cos(math.radians(15))) / RANGE, abs=1e-12)
    assert r[0] == 1.0 and r[5] == 1.0


def test_a_rim_pressed_into_a_wall_reads_zero_not_past_the_wall():
    # facing +x, overlapping the wall y = 0 by 0.005 (the collision slop allows 0.01): the
    # left ray's rim point lies beyond the wall, yet the ray reads 0, not "nothing in range"
    r = _cast(BOX, [100.0, R - 0.005], 0.0)[0]
    assert r[0] == 0.0
    # facing the wall x = 0 from 0.005 away: the front pair starts 15 degrees off the axis
    r = _cast(BOX, [R + 0.005, 50.0], math.pi)[0]
    expected = (R + 0.005 - R * math.cos(math.radians(15))) / RANGE
    assert r[2] == pytest.approx(expected, abs=1e-12)
    assert np.all(_cast(BOX, [100.0, 50.0], 0.0)[0] == 1.0)


@pytest.mark.parametrize("name", sorted(ARENAS))
def test_vectorised_casts_equal_pymunk_segment_queries(name):
    arena = load_arena(name)
    rng = np.random.default_rng(7)
    x0, y0, x1, y1 = arena.bounds
    pts = rng.uniform([x0, y0], [x1, y1], size=(4000, 2))
    pts = pts[arena.contains(pts)]
    e = arena.walls[:, 2:] - arena.walls[:, :2]
    rel = pts[:, None] - arena.walls[None, :, :2]
    t = np.clip(np.einsum("mwk,wk->mw", rel, e) / np.einsum("wk,wk->w", e, e), 0, 1)
    clear = np.linalg.norm(rel - t[..., None] * e, axis=-1).min(1) > R + 0.1
    pts = pts[clear][:400]
    headings = rng.uniform(0, 2 * np.pi, len(pts))
    ours = _cast(arena, pts, headings)
    space = pymunk.Space()
    for x1_, y1_, x2_, y2_ in arena.walls:
        space.add(pymunk.Segment(space.static_body, (x1_, y1_), (x2_, y2_), 0.0))
    vec = np.stack([np.cos(headings), np.sin(headings)], 1)
    qx, qy, dx, dy = LAYOUT.world_rays(pts, vec[:, 0], vec[:, 1])
    expected = np.ones_like(ours)
    for i in range(len(pts)):
        for k in range(8):
            direction = np.array([dx[i, k], dy[i, k]])
            rim = np.array([qx[i, k], qy[i, k]]) + LAYOUT.rim_units[k] * direction
            end = rim + RANGE * direction
            hit = space.segment_query_first(tuple(rim), tuple(end), 0.0, pymunk.ShapeFilter())
            if hit is not None:
                expected[i, k] = hit.alpha
    assert len(pts) >= 300
    assert np.abs(ours - expected).max() < 1e-6
    assert (expected < 1).mean() > 0.2  # plenty of rays actually hit something


def test_in_a_shared_arena_a_robot_sees_the_robot_in_front():
    xy = np.array([[100.0, 50.0], [120.0, 50.0]])
    shared = _cast(BOX, xy, [0.0, 0.0], robot_radius=R)
    lateral = R * math.sin(math.radians(15))
    hit = 20 - math.sqrt(R * R - lateral * lateral)  # along the offset front ray, from its origin
    expected = (hit - R * math.cos(math.radians(15))) / RANGE
    assert shared[0, 2] == pytest.approx(expected, abs=1e-12)
    assert shared[0, 3] == pytest.approx(expected, abs=1e-12)
    assert shared[1, 6] == pytest.approx(expected, abs=1e-12)  # and the other sees it behind
    assert shared[0, 6] == 1.0  # nobody behind the first one
    isolated = _cast(BOX, xy, [0.0, 0.0])
    assert isolated[0, 2] == 1.0  # isolated robots never see each other


def test_world_in_shared_mode_senses_other_robots_and_isolated_does_not():
    for mode, sees in (("shared", True), ("isolated", False)):
        world = World(BOX, mode=mode)
        world.add_robots(2)
        world.physics.place([0, 1], np.array([[100.0, 50.0], [125.0, 50.0]]))
        world.xy[:] = [[100.0, 50.0], [125.0, 50.0]]
        readings = world.sense()
        assert (readings[0, 2] < 1.0) == sees


def test_the_compiled_cast_equals_the_numpy_cast_it_replaced():
    """Within 1e-12, not to the bit: numpy's complex product fuses multiplies and adds where
    the CPU has FMA (a quarter of its products differ from the plain formula in the last bit
    on this project's AVX-512 machine), so the numpy cast's last bits depended on the CPU; the
    compiled cast computes the plain formula, in a fixed order, on any machine."""
    from tests.world_server import numpy_rays

    rng = np.random.default_rng(11)
    for name in ("hard", "medium"):
        arena = load_arena(name)
        index = WallIndex(arena.walls, arena.bounds, R + RANGE)
        x0, y0, x1, y1 = arena.bounds
        pts = rng.uniform([x0 + 1, y0 + 1], [x1 - 1, y1 - 1], (3000, 2))
        h = rng.uniform(0, 2 * np.pi, len(pts))
        vec = np.stack([np.cos(h), np.sin(h)], axis=1)
        got = cast_rays(pts, vec, LAYOUT, index)
        want = numpy_rays.cast_rays(pts, vec, LAYOUT, index)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        # a shared arena: 40 robots crowded near one point see each other's discs
        crowd = arena.start_xy + rng.normal(0, 25, (40, 2))
        crowd = crowd[arena.contains(crowd)]
        vc = vec[: len(crowd)]
        got = cast_rays(crowd, vc, LAYOUT, index, robot_radius=R)
        want = numpy_rays.cast_rays(crowd, vc, LAYOUT, index, robot_radius=R)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        assert (got < 1).mean() > 0.3
        alone = np.array([cast_rays(crowd[[k]], vc[[k]], LAYOUT, index)[0] for k in range(5)])
        assert np.array_equal(alone, cast_rays(crowd, vc, LAYOUT, index)[:5])  # batch-free


def test_a_robot_outside_the_arena_reads_without_reading_past_the_wall_index():
    """Placed outside the maze (a bad act's place): the cast looks up the nearest cell of its
    wall index; it used to index past its end (a crash of the world)."""
    world = World(load_arena("hard"), mode="isolated")
    for _ in range(4):
        world.add_robot(start_slot=0)
    far = np.array([[-500.0, 40.0], [40.0, 9000.0], [1e6, -1e6], [100.0, 100.0]])
    world.place(np.arange(4), far, np.zeros(4))
    readings = world.sense()
    assert np.isfinite(readings).all() and ((readings >= 0) & (readings <= 1)).all()
    inside = World(load_arena("hard"), mode="isolated")
    inside.add_robot(start_slot=0)
    inside.place(np.arange(1), far[3:], np.zeros(1))
    assert np.array_equal(inside.sense()[0], readings[3])  # the others change nothing
