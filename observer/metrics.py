"""The paper's performance indicators: patrolling p(l) and reaching the goal.

Patrolling (Delarboulas et al. 2010, section 4): "the percentage p(l) of squares in the arena
that have been visited at least l times". Here (DESIGN.md section 4) the squares are the cells
of side ``cell_side`` (8 by default, the robot radius; the paper does not state its grid)
whose centre lies inside the outer wall, and a cell's visit count for a set of individuals is
the number of individuals whose trajectory (robot centre, every step) entered it (``visits =
"individuals"``), or, with ``visits = "steps"``, the number of time steps the individuals
spent in it (the paper does not say which it counts). Sets:
``best100`` = the 100 individuals of a run with the highest fitness (ties: the earlier
evaluation), ``all`` = every individual of the run. Per run, then mean and sample standard
deviation (ddof = 1) over the runs, as Table 1.

Goal: whether an individual came within 20 units of the goal point (the farthest chamber).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from world_server.arena import CellGrid
from world_server.trace import coarse_of

SELECTIONS = ("best100", "all")


@dataclass(frozen=True)
class MetricsConfig:
    cell_sides: tuple[float, ...] = (8.0, 16.0, 20.0)
    levels: tuple[int, ...] = (2, 5, 10)
    best_count: int = 100
    goal_radius_units: float = 20.0
    visits: Literal["individuals", "steps"] = "individuals"

    def __post_init__(self) -> None:
        if self.visits not in ("individuals", "steps"):
            raise ValueError(f"visits must be 'individuals' or 'steps', got {self.visits!r}")
        if not self.cell_sides or any(s <= 0 or s % 4 for s in self.cell_sides):
            raise ValueError("cell_sides must be positive multiples of 4 (the visit grid)")
        if not self.levels or any(lv < 1 for lv in self.levels):
            raise ValueError("levels must be >= 1")
        if self.best_count < 1:
            raise ValueError("best_count must be >= 1")


def visit_counts(cells_per_individual: Sequence[np.ndarray], grid: CellGrid) -> np.ndarray:
    """Per cell, how many individuals entered it: (rows * cols,) counts. (One pass over all
    the individuals: a cell listed twice for one individual counts once.)"""
    if not len(cells_per_individual):
        return np.zeros(grid.n_cells, dtype=np.int64)
    sizes = [len(c) for c in cells_per_individual]
    cells = np.concatenate(cells_per_individual).astype(np.int64)
    entered = np.zeros((len(sizes), grid.n_cells), dtype=bool)
    entered[np.repeat(np.arange(len(sizes)), sizes), cells] = True
    return entered.sum(axis=0, dtype=np.int64)


def step_counts(
    fine_cells: Sequence[np.ndarray], fine_steps: Sequence[np.ndarray], fine: CellGrid,
    grid: CellGrid,
) -> np.ndarray:  # fmt: skip
    """Per cell of `grid`, the time steps the individuals spent in it: (rows * cols,) counts,
    from each individual's cells of the `fine` grid and the steps in each
    (`world_server.trace`)."""
    if not len(fine_cells):
        return np.zeros(grid.n_cells, dtype=np.int64)
    cells = np.concatenate(fine_cells).astype(np.int64)
    steps = np.concatenate(fine_steps).astype(np.int64)
    coarse = coarse_of(cells, fine, grid)
    return np.bincount(coarse, weights=steps, minlength=grid.n_cells).astype(np.int64)


def patrolling(counts: np.ndarray, grid: CellGrid, levels: Sequence[int]) -> dict[int, float]:
    """p(l) in percent of the arena's cells (centre inside the outer wall), for each l."""
    inside = grid.inside.ravel()
    n = int(inside.sum())
    return {int(lv): 100.0 * int(np.count_nonzero(counts[inside] >= lv)) / n for lv in levels}


def select(fitness: np.ndarray, selection: str, best_count: int = 100) -> np.ndarray:
    """Indices of the individuals in `selection` (best100: highest fitness, earlier first)."""
    if selection == "all":
        return np.arange(len(fitness))
    if selection == "best100":
        order = np.lexsort((np.arange(len(fitness)), -np.asarray(fitness)))
        return np.sort(order[:best_count])
    raise ValueError(f"unknown selection {selection!r}; expected one of {SELECTIONS}")


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof = 1; 0 for a single value)."""
    v = np.asarray(values, dtype=float)
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


@dataclass(frozen=True)
class GoalStats:
    fraction: float  # of individuals that came within the goal radius
    first_evaluation: int | None  # the first one that did (None: never)


def goal_stats(reached: np.ndarray) -> GoalStats:
    r = np.asarray(reached, dtype=bool)
    hits = np.flatnonzero(r)
    return GoalStats(float(r.mean()) if len(r) else 0.0, int(hits[0]) if len(hits) else None)
