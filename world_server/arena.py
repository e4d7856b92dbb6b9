"""Arenas: wall segments, start pose, goal point, outer wall and the metric cell grid.

Coordinates are those of the Lehman & Stanley (2008) maze files: y axis down, heading 0 = +x,
a growing heading turns clockwise on screen. The packaged ``medium`` and ``hard`` arenas are
``medium_maze.txt`` and ``hard_maze.txt`` of Lehman's novelty-search code
(github.com/jal278/novelty-search-cpp), converted to JSON. Those raw files leave gaps of
0.5-9 units where walls should meet; `close_gaps` extends each such wall end along its own
direction until it meets the wall it was drawn towards, so no ray or robot leaks out.

An arena file is a JSON object with ``name``, ``bounds`` ``[xmin, ymin, xmax, ymax]``,
``walls`` (a list of ``[x1, y1, x2, y2]``), ``start`` ``{x, y, heading_deg}`` and ``goal``
``{x, y}``; other keys (``title``, ``source``, ``notes``...) are kept as documentation.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from swarm_protocol.errors import ArenaError

#: Packaged arenas, by name. A new arena is one JSON file in ``world_server/arenas/``.
ARENAS: dict[str, str] = {"medium": "medium.json", "hard": "hard.json"}

#: Wall ends closer than this to another wall (along their own direction) are joined to it.
#: The raw Lehman files leave gaps of 0.5-9 units; their real openings are 20 units or wider.
JOIN_TOLERANCE_UNITS = 10.0
_EPS = 1e-9


@dataclass(frozen=True)
class Arena:
    """A closed maze. ``walls`` are the gap-closed segments, shape (W, 4) as x1, y1, x2, y2."""

    name: str
    walls: np.ndarray
    bounds: tuple[float, float, float, float]
    start_xy: tuple[float, float]
    start_heading_deg: float
    goal_xy: tuple[float, float]
    outer: np.ndarray = field(repr=False)  # (P, 2) vertices of the outer wall, in order
    raw_walls: np.ndarray = field(repr=False)
    meta: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (M, 2) lies inside the outer wall (even-odd rule)."""
        return points_in_polygon(np.asarray(points, dtype=float).reshape(-1, 2), self.outer)

    def grid(self, side_units: float = 8.0) -> CellGrid:
        """The metric grid of square cells of side `side_units` over the arena's bounds."""
        return CellGrid.over(self, side_units)


@dataclass(frozen=True)
class CellGrid:
    """Square cells of side ``side_units`` whose origin is the arena's ``(xmin, ymin)``.

    Cell ``(row, col)`` covers ``[x0 + col*side, x0 + (col+1)*side) x [y0 + row*side, ...)``;
    its flat index is ``row * cols + col``. The arena's cells (DESIGN.md section 4) are those
    whose centre lies inside the outer wall: ``inside`` (rows, cols).
    """

    origin: tuple[float, float]
    side_units: float
    rows: int
    cols: int
    inside: np.ndarray = field(repr=False)

    @classmethod
    def over(cls, arena: Arena, side_units: float) -> CellGrid:
        if not side_units > 0:
            raise ValueError(f"cell side must be > 0, got {side_units}")
        x0, y0, x1, y1 = arena.bounds
        cols = max(1, math.ceil((x1 - x0) / side_units))
        rows = max(1, math.ceil((y1 - y0) / side_units))
        cx = x0 + (np.arange(cols) + 0.5) * side_units
        cy = y0 + (np.arange(rows) + 0.5) * side_units
        centres = np.stack(np.meshgrid(cx, cy), axis=-1).reshape(-1, 2)
        inside = arena.contains(centres).reshape(rows, cols)
        return cls((x0, y0), float(side_units), rows, cols, inside)

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def n_inside(self) -> int:
        return int(self.inside.sum())

    def index(self, points: np.ndarray) -> np.ndarray:
        """Flat cell index of each point (..., 2); points off the grid get the nearest edge cell."""
        p = np.asarray(points, dtype=float)
        col = np.clip(
            ((p[..., 0] - self.origin[0]) // self.side_units).astype(np.int64), 0, self.cols - 1
        )
        row = np.clip(
            ((p[..., 1] - self.origin[1]) // self.side_units).astype(np.int64), 0, self.rows - 1
        )
        return row * self.cols + col


def load_arena(name_or_path: str | Path) -> Arena:
    """Load a packaged arena by name (``medium``, ``hard``) or a custom arena JSON file."""
    key = str(name_or_path)
    if key in ARENAS:
        text = resources.files("world_server.arenas").joinpath(ARENAS[key]).read_text()
        return parse_arena(json.loads(text), source=f"arena {key!r}")
    path = Path(name_or_path)
    if not path.is_file():
        raise ArenaError(
            f"{path}: no such arena file (packaged arenas: {', '.join(sorted(ARENAS))})"
        )
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArenaError(f"{path}: not a readable JSON file ({exc})") from None
    return parse_arena(data, source=str(path))


def parse_arena(data: Any, *, source: str) -> Arena:
    """Validate an arena mapping and build the `Arena`; errors name `source` and the problem."""
    if not isinstance(data, dict):
        raise ArenaError(f"{source}: expected a JSON object, got {type(data).__name__}")
    missing = [k for k in ("name", "bounds", "walls", "start", "goal") if k not in data]
    if missing:
        raise ArenaError(f"{source}: missing key(s) {', '.join(missing)}")
    bounds = _numbers(data["bounds"], 4, source, "bounds")
    if not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
        raise ArenaError(f"{source}: bounds must be [xmin, ymin, xmax, ymax] with min < max")
    walls_in = data["walls"]
    if not isinstance(walls_in, list) or len(walls_in) < 3:
        raise ArenaError(f"{source}: 'walls' must be a list of at least 3 segments")
    raw = np.array([_numbers(w, 4, source, f"walls[{i}]") for i, w in enumerate(walls_in)])
    lengths = np.hypot(raw[:, 2] - raw[:, 0], raw[:, 3] - raw[:, 1])
    if np.any(lengths <= _EPS):
        raise ArenaError(f"{source}: walls[{int(np.argmin(lengths))}] has zero length")
    start = _point(data["start"], source, "start", heading=True)
    goal = _point(data["goal"], source, "goal")
    walls = close_gaps(raw)
    outer = outer_polygon(walls)
    if outer is None:
        raise ArenaError(f"{source}: the outer wall is not a closed polygon (a gap lets rays out)")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ArenaError(f"{source}: 'name' must be a non-empty string")
    arena = Arena(
        name=name,
        walls=walls,
        bounds=tuple(bounds),
        start_xy=(start[0], start[1]),
        start_heading_deg=start[2],
        goal_xy=(goal[0], goal[1]),
        outer=outer,
        raw_walls=raw,
        meta={k: v for k, v in data.items() if k not in ("walls", "bounds", "start", "goal")},
    )
    if not arena.contains(np.array([arena.start_xy]))[0]:
        raise ArenaError(f"{source}: start {arena.start_xy} lies outside the outer wall")
    if not arena.contains(np.array([arena.goal_xy]))[0]:
        raise ArenaError(f"{source}: goal {arena.goal_xy} lies outside the outer wall")
    return arena


def close_gaps(walls: np.ndarray, tolerance: float = JOIN_TOLERANCE_UNITS) -> np.ndarray:
    """Extend wall ends that stop short of another wall, so walls that should meet do.

    Two passes move each free wall end forward, along its own direction, to the first wall it
    hits within `tolerance` (the second pass sees the joins of the first). A last pass handles
    nearly parallel walls: an end that still neither touches nor crosses a wall within
    `tolerance` is moved onto another wall's end if one lies within `tolerance`. Ends farther
    than `tolerance` from everything (the maze's openings, 20 units and wider) stay free.
    """
    w = np.array(walls, dtype=float, copy=True)
    for snap in (False, False, True):
        for i in range(len(w)):
            for end in (0, 1):
                _join_end(w, i, end, tolerance, snap=snap)
    return w


def _join_end(w: np.ndarray, i: int, end: int, tol: float, *, snap: bool) -> None:
    p = w[i, 2 * end : 2 * end + 2].copy()
    q = w[i, 2 - 2 * end : 4 - 2 * end]
    length = float(np.hypot(*(p - q)))
    u = (p - q) / length
    others = np.delete(w, i, axis=0)
    a, b = others[:, :2], others[:, 2:]
    if np.any(_distance_to_segments(p, a, b) <= 1e-7):
        return  # already touching a wall
    e = b - a
    denom = u[0] * e[:, 1] - u[1] * e[:, 0]
    ap = a - p
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (ap[:, 0] * e[:, 1] - ap[:, 1] * e[:, 0]) / denom  # along u from p
        s = (ap[:, 0] * u[1] - ap[:, 1] * u[0]) / denom  # along the other wall
    on_other = (np.abs(denom) > _EPS) & (s >= -_EPS) & (s <= 1 + _EPS)
    if not snap:
        ahead = on_other & (lam > 0) & (lam <= tol)
        if np.any(ahead):
            w[i, 2 * end : 2 * end + 2] = p + u * lam[ahead].min()
        return
    if np.any(on_other & (lam >= -min(tol, length)) & (lam <= tol)):
        return  # crosses a wall near this end: closed
    ends = np.concatenate([a, b])
    d = np.hypot(*(ends - p).T)
    if d.min() <= tol:
        w[i, 2 * end : 2 * end + 2] = ends[np.argmin(d)]


def wall_gaps(points: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """The distance (M, W) from each point (M, 2) to each wall (W, 4: x1, y1, x2, y2)."""
    a = walls[:, :2]
    e = walls[:, 2:] - a
    rel = points[:, None, :] - a[None]
    t = np.clip(np.einsum("mwk,wk->mw", rel, e) / np.einsum("wk,wk->w", e, e), 0, 1)
    return np.linalg.norm(rel - t[..., None] * e[None], axis=-1)


def _distance_to_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    e = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.einsum("ij,ij->i", e, e), 0.0, 1.0)
    closest = a + e * t[:, None]
    return np.hypot(*(closest - p).T)


def outer_polygon(walls: np.ndarray) -> np.ndarray | None:
    """The outer wall as a closed polygon (P, 2), or None when it does not close.

    The walls are split at every crossing into a planar graph; the boundary of its unbounded
    face is walked from the leftmost vertex, and spurs (edges walked out and back, such as wall
    tips that poke outside) are removed. What remains is a cycle if and only if the outer wall
    encloses a region; a gap leaves no cycle at all.
    """
    verts, adj = _planar_graph(np.asarray(walls, dtype=float))
    # a wall shorter than the vertices' resolution (1e-6 units) is one vertex and no edge:
    # such a vertex lies on no boundary, and must not be where the walk starts
    linked = np.flatnonzero([len(n) > 0 for n in adj])
    if len(linked) < 3:
        return None
    start = int(linked[np.lexsort((verts[linked, 1], verts[linked, 0]))[0]])
    # Arrive at the leftmost vertex from the west; keep the unbounded face on the left.
    prev_dir = math.pi
    v = start
    walk = [start]
    first_edge = None
    for _ in range(4 * sum(len(n) for n in adj) + 4):
        nxt = _next_clockwise(verts, adj[v], v, prev_dir)
        if first_edge is None:
            first_edge = (v, nxt)
        elif (v, nxt) == first_edge:
            break
        prev_dir = math.atan2(verts[v, 1] - verts[nxt, 1], verts[v, 0] - verts[nxt, 0])
        v = nxt
        walk.append(v)
    else:
        return None
    cycle = _remove_spurs(walk[:-1])
    if len(cycle) < 3 or len(set(cycle)) != len(cycle):
        return None
    return verts[cycle]


def _planar_graph(walls: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
    n = len(walls)
    a, b = walls[:, :2], walls[:, 2:]
    e = b - a
    params: list[list[float]] = [[0.0, 1.0] for _ in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            denom = e[i, 0] * e[j, 1] - e[i, 1] * e[j, 0]
            if abs(denom) <= _EPS:
                continue
            d = a[j] - a[i]
            t = (d[0] * e[j, 1] - d[1] * e[j, 0]) / denom
            s = (d[0] * e[i, 1] - d[1] * e[i, 0]) / denom
            if -1e-9 <= t <= 1 + 1e-9 and -1e-9 <= s <= 1 + 1e-9:
                params[i].append(min(max(t, 0.0), 1.0))
                params[j].append(min(max(s, 0.0), 1.0))
    index: dict[tuple[int, int], int] = {}
    verts: list[tuple[float, float]] = []

    def vertex(pt: np.ndarray) -> int:
        key = (round(pt[0] * 1e6), round(pt[1] * 1e6))
        if key not in index:
            index[key] = len(verts)
            verts.append((pt[0], pt[1]))
        return index[key]

    edges: set[tuple[int, int]] = set()
    for i in range(n):
        ids = [vertex(a[i] + e[i] * t) for t in sorted(set(params[i]))]
        for u, v in itertools.pairwise(ids):
            if u != v:
                edges.add((min(u, v), max(u, v)))
    adj: list[list[int]] = [[] for _ in verts]
    for u, v in edges:
        adj[u].append(v)
        adj[v].append(u)
    return np.array(verts), adj


def _next_clockwise(verts: np.ndarray, nbrs: list[int], v: int, back_dir: float) -> int:
    """The neighbour whose direction comes first clockwise (decreasing angle) after back_dir."""
    best, best_turn = nbrs[0], math.inf
    for w in nbrs:
        ang = math.atan2(verts[w, 1] - verts[v, 1], verts[w, 0] - verts[v, 0])
        turn = (back_dir - ang) % (2 * math.pi)
        if turn <= 1e-12:
            turn = 2 * math.pi  # going straight back is the last resort
        if turn < best_turn:
            best, best_turn = w, turn
    return best


def _remove_spurs(walk: list[int]) -> list[int]:
    cycle = list(walk)
    changed = True
    while changed and len(cycle) >= 3:
        changed = False
        for k in range(len(cycle)):
            if cycle[k - 1] == cycle[(k + 1) % len(cycle)]:
                # ... a, b, a ...  -> drop b and one a
                del cycle[k]
                del cycle[k - 1 if k > 0 else -1]
                changed = True
                break
    return cycle


def points_in_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test of points (M, 2) against the polygon (P, 2)."""
    x, y = points[:, 0:1], points[:, 1:2]
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    crosses = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    return np.count_nonzero(crosses & (x < x_at), axis=1) % 2 == 1


def _numbers(value: Any, n: int, source: str, what: str) -> list[float]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ArenaError(f"{source}: {what} must be a list of {n} numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ArenaError(f"{source}: {what} must hold finite numbers, got {value!r}")
        out.append(float(v))
    return out


def _point(value: Any, source: str, what: str, heading: bool = False) -> list[float]:
    keys = ("x", "y", "heading_deg") if heading else ("x", "y")
    if not isinstance(value, dict):
        raise ArenaError(f"{source}: {what} must be an object with keys {', '.join(keys)}")
    lacking = [k for k in keys[:2] if k not in value]
    if lacking:
        raise ArenaError(f"{source}: {what} is missing {', '.join(lacking)}")
    vals = [value[k] for k in keys[:2]] + ([value.get("heading_deg", 0.0)] if heading else [])
    return _numbers(vals, len(keys), source, what)
