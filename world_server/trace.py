"""What each robot visited during its current evaluation: cells, closest approach to the goal.

The world knows positions (the robots do not), so the world records them. Visits are marked
on a fine grid of side `FINE_CELL_UNITS` whose origin is the arena's ``(xmin, ymin)``; the
metric grids of DESIGN.md section 4 (sides 8, 16, 20 by default) nest in it, so one visit
record per evaluation serves every cell side (`coarsen`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from world_server.arena import Arena, CellGrid

FINE_CELL_UNITS = 4.0


@dataclass(frozen=True)
class Trace:
    """One evaluation of one robot, as the world saw it."""

    fine_cells: np.ndarray  # sorted fine-cell ids the robot's centre entered (uint16)
    end_xy: tuple[float, float]
    end_heading_rad: float
    goal_distance_units: float  # closest approach of the robot's centre to the goal point
    goal_reached: bool  # came within the goal radius
    path_units: float  # distance travelled: the sum of |translation achieved| over the steps


class VisitTracker:
    """Per-robot visit bitmaps on the fine grid, updated every tick for all robots at once."""

    def __init__(self, arena: Arena, capacity: int, *, goal_radius_units: float = 20.0) -> None:
        self.grid = arena.grid(FINE_CELL_UNITS)
        if self.grid.n_cells >= 2**16:
            raise ValueError("arena too large for 16-bit fine-cell ids")
        self.goal = np.array(arena.goal_xy, dtype=float)
        self.goal_radius = float(goal_radius_units)
        self._visited = np.zeros((0, self.grid.n_cells), dtype=bool)
        self._best_d2 = np.zeros(0)
        self._path = np.zeros(0)
        self._origin = np.array(self.grid.origin)
        self._inv = 1.0 / self.grid.side_units
        self._cols = np.array([1, self.grid.cols], dtype=np.int64)
        self._max_cell = np.array([self.grid.cols - 1, self.grid.rows - 1], dtype=np.int64)
        self.resize(capacity)

    def resize(self, capacity: int) -> None:
        grow = capacity - len(self._best_d2)
        if grow > 0:
            self._visited = np.vstack(
                [self._visited, np.zeros((grow, self.grid.n_cells), dtype=bool)]
            )
            self._best_d2 = np.concatenate([self._best_d2, np.full(grow, np.inf)])
            self._path = np.concatenate([self._path, np.zeros(grow)])
        self._rows = np.arange(len(self._best_d2))

    def record(self, xy: np.ndarray, translation_units: np.ndarray) -> None:
        """Mark the cells of every robot's position (N, 2) after a step, and add the step's
        achieved translation (N,) to its path (rows of removed robots: NaN)."""
        cr = ((xy - self._origin) * self._inv).astype(np.int64)
        np.minimum(np.maximum(cr, 0, out=cr), self._max_cell, out=cr)  # np.clip: 2x slower
        self._visited[self._rows, cr @ self._cols] = True
        d = xy - self.goal
        np.minimum(self._best_d2, np.einsum("ij,ij->i", d, d), out=self._best_d2)
        self._path += np.abs(translation_units)

    def finish(self, row: int, xy: np.ndarray, heading_rad: float) -> Trace:
        """Close robot `row`'s evaluation (its last pose given) and start a fresh record."""
        cells = np.flatnonzero(self._visited[row]).astype(np.uint16)
        dist = float(np.sqrt(self._best_d2[row]))
        path = float(self._path[row])
        self.clear(row)
        end = (float(xy[0]), float(xy[1]))
        return Trace(cells, end, float(heading_rad), dist, dist <= self.goal_radius, path)

    def clear(self, row: int) -> None:
        self._visited[row] = False
        self._best_d2[row] = np.inf
        self._path[row] = 0.0


def coarsen(fine_cells: np.ndarray, fine: CellGrid, coarse: CellGrid) -> np.ndarray:
    """The coarse-grid cells (sorted, unique) containing the given fine-grid cells."""
    ratio = coarse.side_units / fine.side_units
    if abs(ratio - round(ratio)) > 1e-9 or coarse.origin != fine.origin:
        raise ValueError(
            f"a grid of side {coarse.side_units} does not nest in side {fine.side_units}"
        )
    r = round(ratio)
    rows, cols = np.divmod(np.asarray(fine_cells, dtype=np.int64), fine.cols)
    return np.unique((rows // r) * coarse.cols + cols // r)
