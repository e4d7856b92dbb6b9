"""Arenas: the packaged mazes, gap closing, the outer wall, the cell grid, bad files."""

import json
from importlib import resources

import numpy as np
import pytest

from swarm_protocol.errors import ArenaError
from world_server.arena import ARENAS, close_gaps, load_arena, outer_polygon, parse_arena

SQUARE = {
    "name": "square",
    "bounds": [0, 0, 80, 80],
    "walls": [[0, 0, 80, 0], [80, 0, 80, 80], [80, 80, 0, 80], [0, 80, 0, 0]],
    "start": {"x": 40, "y": 40, "heading_deg": 0},
    "goal": {"x": 70, "y": 70},
}


def _first_hits(origins, angles, walls):
    """Distance to the first wall along each ray (inf if none): an independent ray cast."""
    d = np.stack([np.cos(angles), np.sin(angles)], -1)  # (R, 2)
    a, e = walls[:, :2], walls[:, 2:] - walls[:, :2]
    best = np.full((len(origins), len(angles)), np.inf)
    for (ax, ay), (ex, ey) in zip(a, e, strict=True):
        denom = d[:, 0] * ey - d[:, 1] * ex
        wx, wy = ax - origins[:, 0:1], ay - origins[:, 1:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (wx * ey - wy * ex) / denom
            s = (wx * d[:, 1] - wy * d[:, 0]) / denom
        ok = (t > 0) & (s >= 0) & (s <= 1)
        best = np.minimum(best, np.where(ok, t, np.inf))
    return best


def _interior_points(arena, n, rng):
    x0, y0, x1, y1 = arena.bounds
    pts = rng.uniform([x0, y0], [x1, y1], size=(20 * n, 2))
    return pts[arena.contains(pts)][:n]


@pytest.mark.parametrize("name", sorted(ARENAS))
def test_packaged_arena_keeps_the_lehman_coordinates(name):
    arena = load_arena(name)
    raw = json.loads(resources.files("world_server.arenas").joinpath(ARENAS[name]).read_text())
    assert arena.raw_walls.tolist() == [list(map(float, w)) for w in raw["walls"]]
    assert arena.start_xy == (raw["start"]["x"], raw["start"]["y"])
    assert arena.goal_xy == (raw["goal"]["x"], raw["goal"]["y"])
    moved = np.abs(arena.walls - arena.raw_walls).max(axis=1)
    assert moved.max() < 10.0, "gap closing only nudges wall ends"
    assert (moved > 0).sum() >= 4, "the raw files have gaps that must be closed"


@pytest.mark.parametrize("name", sorted(ARENAS))
def test_outer_wall_is_a_closed_polygon(name):
    arena = load_arena(name)
    poly = arena.outer
    assert len(poly) >= 4
    # every edge of the polygon runs along a wall
    a, b = arena.walls[:, :2], arena.walls[:, 2:]
    for p, q in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        for f in (0.25, 0.5, 0.75):
            m = p + f * (q - p)
            e = b - a
            t = np.clip(np.einsum("ij,ij->i", m - a, e) / np.einsum("ij,ij->i", e, e), 0, 1)
            assert np.hypot(*(a + t[:, None] * e - m).T).min() < 1e-6
    assert arena.contains(np.array([arena.start_xy, arena.goal_xy])).all()


@pytest.mark.parametrize("name", sorted(ARENAS))
def test_no_ray_leaks_out_of_the_closed_maze(name):
    arena = load_arena(name)
    rng = np.random.default_rng(1)
    pts = _interior_points(arena, 300, rng)
    angles = np.linspace(0, 2 * np.pi, 90, endpoint=False) + 1e-3
    assert np.isfinite(_first_hits(pts, angles, arena.walls)).all()


def test_raw_maze_files_do_leak_rays():
    leaks = 0
    rng = np.random.default_rng(2)
    for name in ARENAS:
        arena = load_arena(name)
        pts = _interior_points(arena, 300, rng)
        angles = np.linspace(0, 2 * np.pi, 360, endpoint=False) + 1e-3
        leaks += int(np.isinf(_first_hits(pts, angles, arena.raw_walls)).sum())
    assert leaks > 0  # so the closure test above tests something


def test_gap_closing_leaves_openings_and_joins_near_misses():
    walls = np.array(
        [
            [0, 0, 100, 0],
            [100, 0, 100, 100],
            [100, 100, 0, 100],
            [0, 100, 0, 3.0],  # stops 3 units short of the first wall
            [50, 100, 50, 60],
        ]
    )  # a free end 60 units from anything: an opening
    closed = close_gaps(walls)
    assert closed[3].tolist() == [0, 100, 0, 0]
    assert closed[4].tolist() == [50, 100, 50, 60]


def test_open_outer_wall_is_rejected():
    walls = np.array(
        [[0, 0, 100, 0], [100, 0, 100, 100], [100, 100, 0, 100], [0, 100, 0, 40]]
    )  # a 40-unit hole
    assert outer_polygon(close_gaps(walls)) is None
    bad = dict(SQUARE, walls=walls.tolist())
    with pytest.raises(ArenaError, match="outer wall is not a closed polygon"):
        parse_arena(bad, source="holey.json")


def test_a_wall_shorter_than_the_vertex_resolution_is_a_clear_error_not_a_crash():
    """A wall of 3.6e-8 units is one vertex with no edge (vertices merge within 1e-6 units):
    it was the leftmost vertex, where the walk round the outer wall started with no way on
    (IndexError, found by the fuzz test). It now starts at the leftmost vertex with an edge;
    these walls close nothing, and the arena is refused with the file's name."""
    walls = [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 1.0, 0.0], [-3.602007044794253e-08, 11, 0.0, 11]]
    assert outer_polygon(close_gaps(np.array(walls))) is None
    with pytest.raises(ArenaError, match=r"tiny\.json"):
        parse_arena(dict(SQUARE, walls=walls), source="tiny.json")
    # the same speck beside a closed square leaves the square's outer wall as it was
    square = [[0, 0, 100, 0], [100, 0, 100, 100], [100, 100, 0, 100], [0, 100, 0, 0]]
    speck = [[-1e-8, 50.0, -1e-9, 50.0]]
    want = outer_polygon(np.array(square, dtype=float))
    got = outer_polygon(np.array(square + speck, dtype=float))
    assert want is not None and got is not None
    assert np.array_equal(np.sort(got, axis=0), np.sort(want, axis=0))


def test_custom_arena_loads_from_a_json_file(tmp_path):
    path = tmp_path / "square.json"
    path.write_text(json.dumps(SQUARE))
    arena = load_arena(path)
    assert arena.name == "square"
    assert arena.contains(np.array([[1, 1], [79, 79]])).all()
    assert not arena.contains(np.array([[-1, 40], [81, 40]])).any()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"walls": None}, "'walls' must be a list of at least 3"),
        ({"walls": [[0, 0, 80, 0], [80, 0, 80, 80]]}, "at least 3 segments"),
        ({"walls": [[0, 0, 80, 0], [80, 0, float("nan"), 80], [80, 80, 0, 0]]}, "finite numbers"),
        (
            {"walls": [[0, 0, 80, 0], [80, 0, 80], [80, 80, 0, 0]]},
            r"walls\[1\] must be a list of 4",
        ),
        ({"start": {"x": 500, "y": 40}}, "start .* lies outside the outer wall"),
        ({"start": {"x": 40}}, "start is missing y"),
        ({"bounds": [0, 0, 0, 80]}, "min < max"),
        ({"goal": "far away"}, "goal must be an object"),
    ],
)
def test_malformed_arena_names_the_file_and_the_problem(tmp_path, change, message):
    data = {**SQUARE, **change}
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ArenaError, match=message) as err:
        load_arena(path)
    assert "broken.json" in str(err.value)


def test_missing_keys_and_bad_json_are_reported(tmp_path):
    path = tmp_path / "partial.json"
    path.write_text(json.dumps({"name": "x", "walls": []}))
    with pytest.raises(ArenaError, match=r"missing key.*bounds.*start.*goal"):
        load_arena(path)
    path.write_text("{not json")
    with pytest.raises(ArenaError, match=r"partial\.json: not a readable JSON"):
        load_arena(path)
    with pytest.raises(ArenaError, match="no such arena file"):
        load_arena(tmp_path / "nope.json")


def test_cell_grid_of_a_square_arena():
    arena = parse_arena(SQUARE, source="square")
    grid = arena.grid(8)
    assert (grid.rows, grid.cols) == (10, 10)
    assert grid.n_inside == 100
    assert grid.index(np.array([[0.5, 0.5], [79.5, 0.5], [8.0, 16.0]])).tolist() == [0, 9, 21]
    coarse = arena.grid(20)
    assert (coarse.rows, coarse.cols, coarse.n_inside) == (4, 4, 16)


@pytest.mark.parametrize("name", sorted(ARENAS))
def test_cell_grid_keeps_only_cells_inside_the_outer_wall(name):
    arena = load_arena(name)
    grid = arena.grid(8)
    assert 0.8 * grid.n_cells < grid.n_inside < grid.n_cells
    rows, cols = np.nonzero(~grid.inside)
    centres = np.stack([grid.origin[0] + (cols + 0.5) * 8, grid.origin[1] + (rows + 0.5) * 8], 1)
    assert not arena.contains(centres).any()
