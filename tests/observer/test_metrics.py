"""Patrolling p(l) and the goal metric on hand-made trajectories."""

import numpy as np
import pytest

from observer.metrics import (
    MetricsConfig,
    goal_stats,
    mean_std,
    patrolling,
    select,
    step_counts,
    visit_counts,
)
from world_server.arena import load_arena, parse_arena
from world_server.trace import VisitTracker, coarsen, coarsen_all

SQUARE = parse_arena(
    {
        "name": "square",
        "bounds": [0, 0, 80, 80],
        "walls": [[0, 0, 80, 0], [80, 0, 80, 80], [80, 80, 0, 80], [0, 80, 0, 0]],
        "start": {"x": 4, "y": 4},
        "goal": {"x": 76, "y": 76},
    },
    source="square",
)


def _track(paths):
    """Run a VisitTracker over hand-made paths (each a list of points); return the traces."""
    tracker = VisitTracker(SQUARE, len(paths), goal_radius_units=20.0)
    steps = max(len(p) for p in paths)
    for t in range(steps):
        xy = np.array([p[min(t, len(p) - 1)] for p in paths], dtype=float)
        tracker.record(xy, np.ones(len(paths)))
    return [tracker.finish(i, np.array(p[-1], float), 0.0) for i, p in enumerate(paths)]


def test_patrolling_counts_individuals_not_steps():
    grid = SQUARE.grid(8)  # 10 x 10 cells, all inside
    # individual 0 sweeps the first row back and forth (many steps, still one visit per
    # cell); individual 1 crosses the first two cells; individual 2 stays in cell 0
    row0 = [(4 + 8 * c, 4) for c in range(10)] * 3
    traces = _track([row0, [(4, 4), (12, 4)], [(3, 3), (5, 5)]])
    fine = SQUARE.grid(4)
    cells = [coarsen(t.fine_cells, fine, grid) for t in traces]
    counts = visit_counts(cells, grid)
    assert counts[0] == 3 and counts[1] == 2 and counts[2:10].tolist() == [1] * 8
    p = patrolling(counts, grid, (1, 2, 3, 4))
    assert p == {1: 10.0, 2: 2.0, 3: 1.0, 4: 0.0}


def test_step_counts_add_the_time_spent_in_each_cell():
    grid = SQUARE.grid(8)
    # the same paths, counted by time steps: 30 steps each (a shorter path holds its last
    # point), so what an individual spent in a cell weighs, not only that it entered it
    row0 = [(4 + 8 * c, 4) for c in range(10)] * 3
    paths = [row0, [(4, 4), (12, 4)], [(3, 3), (5, 5)]]
    traces = _track(paths)
    fine = SQUARE.grid(4)
    assert [int(t.fine_steps.sum()) for t in traces] == [30, 30, 30]
    counts = step_counts([t.fine_cells for t in traces], [t.fine_steps for t in traces], fine, grid)
    # cell 0: 3 passes of individual 0, 1 step of individual 1, all 30 of individual 2;
    # cell 1: 3 passes, and individual 1's other 29 steps
    assert counts[0] == 3 + 1 + 30 and counts[1] == 3 + 29 and counts[2:10].tolist() == [3] * 8
    assert counts.sum() == 90
    assert patrolling(counts, grid, (2, 4)) == {2: 10.0, 4: 2.0}
    with pytest.raises(ValueError, match="visits"):
        MetricsConfig(visits="seconds")


def test_cells_outside_the_outer_wall_do_not_count():
    tri = parse_arena(
        {
            "name": "tri",
            "bounds": [0, 0, 80, 80],
            "walls": [[0, 0, 80, 0], [80, 0, 0, 80], [0, 80, 0, 0]],
            "start": {"x": 10, "y": 10},
            "goal": {"x": 20, "y": 20},
        },
        source="tri",
    )
    grid = tri.grid(8)
    assert grid.n_inside == 45  # cells whose centre lies under the diagonal x + y < 80
    counts = np.zeros(grid.n_cells, dtype=int)
    counts[0] = 5
    counts[grid.n_cells - 1] = 5  # the far corner, outside the triangle
    assert patrolling(counts, grid, (5,))[5] == pytest.approx(100 / 45)


def test_coarse_grids_nest_in_the_fine_visit_grid():
    fine, g8, g20 = SQUARE.grid(4), SQUARE.grid(8), SQUARE.grid(20)
    traces = _track([[(1, 1), (9, 1), (21, 1), (79, 79)]])
    assert coarsen(traces[0].fine_cells, fine, g8).tolist() == [0, 1, 2, 99]
    assert coarsen(traces[0].fine_cells, fine, g20).tolist() == [0, 1, 15]
    with pytest.raises(ValueError, match="does not nest"):
        coarsen(traces[0].fine_cells, fine, SQUARE.grid(6))


def test_goal_reached_within_twenty_units():
    traces = _track([[(4, 4), (62, 62)], [(4, 4), (60, 60)]])  # 19.8 and 22.6 from the goal
    assert traces[0].goal_reached and not traces[1].goal_reached
    assert traces[0].goal_distance_units == pytest.approx(np.hypot(14, 14))
    assert traces[1].path_units == 2.0
    g = goal_stats(np.array([False, False, True, True, False]))
    assert g.fraction == 0.4 and g.first_evaluation == 2
    assert goal_stats(np.zeros(3, bool)).first_evaluation is None


def test_best100_takes_the_highest_fitness_earlier_first_on_ties():
    fitness = np.array([1.0, 5.0, 3.0, 5.0, 2.0])
    assert select(fitness, "best100", 2).tolist() == [1, 3]
    assert select(fitness, "best100", 3).tolist() == [1, 2, 3]
    assert select(np.array([2.0, 2.0, 2.0]), "best100", 2).tolist() == [0, 1]
    assert select(fitness, "all").tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError):
        select(fitness, "best")


def test_mean_and_sample_std():
    assert mean_std([2.0, 4.0]) == (3.0, pytest.approx(np.sqrt(2)))
    assert mean_std([7.0]) == (7.0, 0.0)


def test_metrics_config_requires_sides_nesting_in_the_visit_grid():
    with pytest.raises(ValueError, match="multiples of 4"):
        MetricsConfig(cell_sides=(8.0, 10.0))


@pytest.mark.parametrize("side", [8.0, 16.0, 20.0])
def test_a_coarse_cell_is_the_one_holding_its_fine_cells_centres(side):
    arena = load_arena("hard")
    fine, coarse = arena.grid(4.0), arena.grid(side)
    rng = np.random.default_rng(int(side))
    cells = np.unique(rng.integers(0, fine.n_cells, 300)).astype(np.uint16)
    rows, cols = cells // fine.cols, cells % fine.cols
    x0, y0 = fine.origin
    centres = np.stack([x0 + (cols + 0.5) * 4.0, y0 + (rows + 0.5) * 4.0], axis=1)
    got = coarsen(cells, fine, coarse)
    assert got.dtype == np.int64
    assert got.tolist() == sorted(set(coarse.index(centres).tolist()))
    assert coarsen(cells[:0], fine, coarse).tolist() == []


def test_a_run_coarsened_at_once_equals_each_evaluation_coarsened():
    arena = load_arena("medium")
    fine, coarse = arena.grid(4.0), arena.grid(16.0)
    rng = np.random.default_rng(3)
    runs = [np.unique(rng.integers(0, fine.n_cells, n)).astype(np.uint16) for n in (5, 0, 90, 1)]
    got = coarsen_all(runs, fine, coarse)
    assert [g.tolist() for g in got] == [coarsen(c, fine, coarse).tolist() for c in runs]
    assert [g.tolist() for g in got][1] == [] and coarsen_all([], fine, coarse) == []
    assert coarsen_all([runs[1]], fine, coarse)[0].tolist() == []


def test_an_individual_counts_once_in_a_cell_it_lists_twice():
    grid = SQUARE.grid(8)
    got = visit_counts([np.array([3, 3, 7]), np.array([], dtype=np.int64), np.array([7, 0])], grid)
    assert got.dtype == np.int64 and len(got) == grid.n_cells
    assert {int(c): int(n) for c, n in enumerate(got) if n} == {0: 1, 3: 1, 7: 2}
    assert visit_counts([], grid).tolist() == [0] * grid.n_cells
