"""What each robot visited during its current evaluation: cells, closest approach to the goal.

The world knows positions (the robots do not), so the world records them. Visits are counted
on a fine grid of side `FINE_CELL_UNITS` whose origin is the arena's ``(xmin, ymin)``: for
each cell, the steps the robot's centre spent in it (so either definition of a cell's visits
can be computed: the individuals that entered it, or the time steps spent in it). The metric
grids of DESIGN.md section 4 (sides 8, 16, 20 by default) nest in it, so one visit record per
evaluation serves every cell side (`coarsen`). `VisitTracker.record` is one compiled loop
over robots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_protocol.compiled import kernel
from world_server.arena import Arena, CellGrid

FINE_CELL_UNITS = 4.0


@dataclass(frozen=True)
class Trace:
    """One evaluation of one robot, as the world saw it."""

    fine_cells: np.ndarray  # sorted fine-cell ids the robot's centre entered (uint16)
    fine_steps: np.ndarray  # the steps it spent in each of them (uint16, saturating)
    end_xy: tuple[float, float]
    end_heading_rad: float
    goal_distance_units: float  # closest approach of the robot's centre to the goal point
    goal_reached: bool  # came within the goal radius
    path_units: float  # distance travelled: the sum of |translation achieved| over the steps
    path_xy: np.ndarray | None = None  # (T, 2) float32 positions after each step, if recorded


class VisitTracker:
    """Per-robot step counts on the fine grid, updated every tick for all robots at once."""

    def __init__(self, arena: Arena, capacity: int, *, goal_radius_units: float = 20.0) -> None:
        self.grid = arena.grid(FINE_CELL_UNITS)
        if self.grid.n_cells >= 2**16:
            raise ValueError("arena too large for 16-bit fine-cell ids")
        self.goal = np.array(arena.goal_xy, dtype=float)
        self.goal_radius = float(goal_radius_units)
        self._steps = np.zeros((0, self.grid.n_cells), dtype=np.uint16)
        self._best_d2 = np.zeros(0)
        self._path = np.zeros(0)
        # origin x, origin y, 1 / side, columns - 1, rows - 1, columns, goal x, goal y
        g = self.grid
        self._geometry = np.array(
            [g.origin[0], g.origin[1], 1.0 / g.side_units, g.cols - 1, g.rows - 1, g.cols,
             self.goal[0], self.goal[1]]
        )  # fmt: skip
        self._record = _record()  # compiled (or loaded) now, before the first tick
        # (capacity, steps, 2) float32 positions of each robot's evaluation so far, and how
        # many; no steps unless the paths are recorded (`record_paths`)
        self._paths = np.zeros((0, 0, 2), dtype=np.float32)
        self._path_n = np.zeros(0, dtype=np.int64)
        self.resize(capacity)

    def record_paths(self, steps: int) -> None:
        """Keep every robot's positions of its current evaluation (up to `steps`), so that
        each `Trace` carries its path (what a recording draws the sms on)."""
        self._paths = np.zeros((len(self._best_d2), steps, 2), dtype=np.float32)
        self._path_n[:] = 0

    def resize(self, capacity: int) -> None:
        grow = capacity - len(self._best_d2)
        if grow > 0:
            self._steps = np.vstack(
                [self._steps, np.zeros((grow, self.grid.n_cells), dtype=np.uint16)]
            )
            self._best_d2 = np.concatenate([self._best_d2, np.full(grow, np.inf)])
            self._path = np.concatenate([self._path, np.zeros(grow)])
            steps = self._paths.shape[1]
            self._paths = np.concatenate(
                [self._paths, np.zeros((grow, steps, 2), dtype=np.float32)]
            )
            self._path_n = np.concatenate([self._path_n, np.zeros(grow, dtype=np.int64)])

    def record(self, xy: np.ndarray, translation_units: np.ndarray) -> None:
        """Count a step in the cell of every robot's position (N, 2) after a step, add the
        step's achieved translation (N,) to its path length and, if recorded, the position to
        its path (rows of removed robots: not finite, skipped)."""
        self._record(
            np.ascontiguousarray(xy, dtype=np.float64),
            np.ascontiguousarray(translation_units, dtype=np.float64),
            self._geometry, self._steps, self._best_d2, self._path, self._paths, self._path_n,
        )  # fmt: skip

    def finish(self, row: int, xy: np.ndarray, heading_rad: float) -> Trace:
        """Close robot `row`'s evaluation (its last pose given) and start a fresh record."""
        cells = np.flatnonzero(self._steps[row])
        steps = self._steps[row, cells]
        dist = float(np.sqrt(self._best_d2[row]))
        path = float(self._path[row])
        path_xy = None
        if self._paths.shape[1]:
            path_xy = self._paths[row, : self._path_n[row]].copy()
        self.clear(row)
        end = (float(xy[0]), float(xy[1]))
        return Trace(
            cells.astype(np.uint16), steps, end, float(heading_rad), dist,
            dist <= self.goal_radius, path, path_xy,
        )  # fmt: skip

    def clear(self, row: int) -> None:
        self._steps[row] = 0
        self._best_d2[row] = np.inf
        self._path[row] = 0.0
        self._path_n[row] = 0


@kernel("void(f8[:, ::1], f8[::1], f8[::1], u2[:, ::1], f8[::1], f8[::1], f4[:, :, ::1], i8[::1])")
def _record(xy, translation, geometry, steps, best_d2, path, paths, count):
    """For each robot: one more step in its cell (saturating at 65535), its squared distance
    to the goal ``dx*dx + dy*dy`` kept if the closest yet, ``|translation|`` added to its path
    length, and its position appended to `paths` while there is room (none: not recorded)."""
    x0, y0, inv, max_col, max_row, cols = (
        geometry[0], geometry[1], geometry[2], geometry[3], geometry[4], geometry[5]
    )  # fmt: skip
    gx, gy = geometry[6], geometry[7]
    for i in range(xy.shape[0]):
        x, y = xy[i, 0], xy[i, 1]
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        col = min(max(int((x - x0) * inv), 0), int(max_col))
        row = min(max(int((y - y0) * inv), 0), int(max_row))
        cell = row * int(cols) + col
        if steps[i, cell] < 65535:
            steps[i, cell] += 1
        dx, dy = x - gx, y - gy
        d2 = dx * dx + dy * dy
        if d2 < best_d2[i]:
            best_d2[i] = d2
        path[i] += abs(translation[i])
        n = count[i]
        if n < paths.shape[1]:
            paths[i, n, 0] = x
            paths[i, n, 1] = y
            count[i] = n + 1


def coarsen(fine_cells: np.ndarray, fine: CellGrid, coarse: CellGrid) -> np.ndarray:
    """The coarse-grid cells (sorted, unique, int64) containing the given fine-grid cells.

    numpy, not a kernel: it runs once an evaluation, and the observer and the report, which
    call it, step no robot, so they need not load numba (52 MB of private memory, and a
    second or two at the observer's first evaluation end).
    """
    marked = np.zeros(coarse.n_cells, dtype=bool)
    marked[coarse_of(np.asarray(fine_cells, dtype=np.int64), fine, coarse)] = True
    return np.flatnonzero(marked)


def coarsen_all(fine_cells: list[np.ndarray], fine: CellGrid, coarse: CellGrid) -> list[np.ndarray]:
    """`coarsen` of each evaluation's cells, for a whole run at once (the report's loops:
    one pass over a run's 2000 evaluations instead of 2000 calls)."""
    if not fine_cells:
        return []
    counts = np.array([len(c) for c in fine_cells])
    cells = np.concatenate(fine_cells).astype(np.int64)
    marked = np.zeros((len(fine_cells), coarse.n_cells), dtype=bool)
    marked[np.repeat(np.arange(len(fine_cells)), counts), coarse_of(cells, fine, coarse)] = True
    rows, cols = np.nonzero(marked)
    return np.split(cols, np.cumsum(np.bincount(rows, minlength=len(fine_cells)))[:-1])


def coarse_of(cells: np.ndarray, fine: CellGrid, coarse: CellGrid) -> np.ndarray:
    """The coarse cell of each fine cell (int64 ids in, int64 ids out), repeats kept."""
    ratio = coarse.side_units / fine.side_units
    if abs(ratio - round(ratio)) > 1e-9 or coarse.origin != fine.origin:
        raise ValueError(
            f"a grid of side {coarse.side_units} does not nest in side {fine.side_units}"
        )
    r = round(ratio)
    return (cells // fine.cols // r) * coarse.cols + cells % fine.cols // r
