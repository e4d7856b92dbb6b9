"""Infra-red distance sensors: 8 rays per robot, cast for all robots in one numpy computation.

Ray order and angle convention (angles in degrees, relative to the robot's heading; a positive
angle turns clockwise on screen, since the y axis points down):

====  =========  ====================  ===========================================
ray   direction  leaves the rim at     meaning
====  =========  ====================  ===========================================
0     -90        -90                   left
1     -45        -45                   front-left
2     0          -pair_offset_deg      front, left of the axis
3     0          +pair_offset_deg      front, right of the axis
4     45         45                    front-right
5     90         90                    right
6     180        180 - pair_offset     back, right of the axis
7     180        180 + pair_offset     back, left of the axis
====  =========  ====================  ===========================================

This is the Roborobo / e-puck layout of DESIGN.md section 3: the two front and the two back
rays are parallel, offset left and right on the rim. Each ray starts on the rim and reaches
`range_units` (32) beyond it. A reading is ``distance / range`` clipped to [0, 1]: 0 = touching,
1 = nothing within range. Rays see walls and, in a shared arena, the other robots' discs.

Each ray is cast from the point of its line nearest the robot's centre (inside the disc), and
its rim distance is subtracted: a robot pressed against a wall (overlapping it by at most the
collision slop) reads 0 rather than seeing past the wall.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

N_RAYS = 8


@dataclass(frozen=True)
class SensorConfig:
    """The IR ray layout; the ray directions themselves are fixed by the layout above."""

    range_units: float = 32.0
    pair_offset_deg: float = 15.0

    def __post_init__(self) -> None:
        if self.range_units <= 0:
            raise ValueError(f"range_units must be > 0, got {self.range_units}")
        if not 0 <= self.pair_offset_deg < 90:
            raise ValueError(f"pair_offset_deg must be in [0, 90), got {self.pair_offset_deg}")


@dataclass(frozen=True)
class RayLayout:
    """Rays in the robot frame: cast origins (8, 2), unit directions (8, 2), rim distances (8,)."""

    origin: np.ndarray
    direction: np.ndarray
    rim_units: np.ndarray
    range_units: float
    complex_columns: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)

    @classmethod
    def build(cls, radius_units: float, config: SensorConfig) -> RayLayout:
        o = config.pair_offset_deg
        direction_deg = np.array([-90, -45, 0, 0, 45, 90, 180, 180], dtype=float)
        rim_deg = np.array([-90, -45, -o, o, 45, 90, 180 - o, 180 + o], dtype=float)
        th, ph = np.radians(direction_deg), np.radians(rim_deg)
        d = np.stack([np.cos(th), np.sin(th)], axis=1)
        rim_point = radius_units * np.stack([np.cos(ph), np.sin(ph)], axis=1)
        rim = np.einsum("ij,ij->i", rim_point, d)  # distance from cast origin to the rim
        origin = rim_point - rim[:, None] * d
        return cls(origin, d, rim, float(config.range_units))

    def __post_init__(self) -> None:
        # per-ray constants as (8, 1) complex columns: origin, conj(origin), dir, conj(dir)
        o = (self.origin[:, 0] + 1j * self.origin[:, 1])[:, None]
        d = (self.direction[:, 0] + 1j * self.direction[:, 1])[:, None]
        object.__setattr__(self, "complex_columns", (o, np.conj(o), d, np.conj(d)))

    def world_rays(
        self, xy: np.ndarray, cos_h: np.ndarray, sin_h: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cast origins (qx, qy) and directions (dx, dy) in arena coordinates, each (N, 8)."""
        c, s = cos_h[:, None], sin_h[:, None]
        ox, oy = self.origin[:, 0], self.origin[:, 1]
        dx, dy = self.direction[:, 0], self.direction[:, 1]
        qx = xy[:, 0:1] + (c * ox - s * oy)
        qy = xy[:, 1:2] + (s * ox + c * oy)
        return qx, qy, c * dx - s * dy, s * dx + c * dy


class WallIndex:
    """Walls prepared for casting, with the walls each grid cell's robots can possibly hit.

    A ray never reaches farther than ``reach_units`` (radius + range) from the robot's
    centre, so a robot in a cell only needs the walls within ``reach + half the cell's
    diagonal`` of the cell's centre: 3-4 of the hard maze's 13 walls on average.
    """

    def __init__(
        self,
        walls: np.ndarray,
        bounds: tuple[float, float, float, float],
        reach_units: float,
        cell_units: float = 8.0,
    ) -> None:
        w = np.asarray(walls, dtype=float)
        n = len(w)
        ex, ey = w[:, 2] - w[:, 0], w[:, 3] - w[:, 1]
        params = np.zeros((n + 1, 4))
        params[:n] = np.stack([w[:, 0], w[:, 1], ex, ey], axis=1)
        params[n] = (1e12, 1e12, 0.0, 0.0)  # a far, zero-length wall that is never hit
        self.params = params
        self.start_c = params[:, 0] + 1j * params[:, 1]  # wall start A as x + iy
        self.edge_c = params[:, 2] + 1j * params[:, 3]  # wall edge E = B - A
        self.inv_cell = 1.0 / float(cell_units)
        self.origin = np.array([bounds[0], bounds[1]], dtype=float)
        # one spare column and row: a robot on the bounds' far edge still has a cell
        self.cols = int(np.ceil((bounds[2] - bounds[0]) / cell_units)) + 1
        self.rows = int(np.ceil((bounds[3] - bounds[1]) / cell_units)) + 1
        self.x0, self.y0 = bounds[0], bounds[1]
        cx = self.x0 + (np.arange(self.cols) + 0.5) * cell_units
        cy = self.y0 + (np.arange(self.rows) + 0.5) * cell_units
        centres = np.stack(np.meshgrid(cx, cy), axis=-1).reshape(-1, 2)
        rel = centres[:, None, :] - w[None, :, :2]
        e = np.stack([ex, ey], axis=1)
        t = np.clip(np.einsum("cwk,wk->cw", rel, e) / np.einsum("wk,wk->w", e, e), 0, 1)
        gap = np.linalg.norm(rel - t[..., None] * e[None], axis=-1)
        near = gap <= reach_units + cell_units * np.sqrt(0.5) + 1e-6
        lists = [np.flatnonzero(row) if row.any() else np.array([n]) for row in near]
        self.counts = np.array([len(x) for x in lists], dtype=np.int64)
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]]).astype(np.int64)
        self.flat = np.concatenate(lists).astype(np.int64)
        self._cell_weights = np.array([1, self.cols], dtype=np.int64)

    def candidates(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pairs (owner robot, wall) to test, grouped by robot, and each robot's first pair.

        Every cell lists at least one wall (a never-hit dummy if none is in reach), so every
        robot owns at least one pair.
        """
        cr = ((xy - self.origin) * self.inv_cell).astype(np.int64)  # robots lie inside bounds
        cell = cr @ self._cell_weights
        counts = self.counts[cell]
        first = counts.cumsum() - counts  # methods, not np.cumsum / np.repeat: their Python
        owner = np.arange(len(xy)).repeat(counts)  # wrappers cost 28% of this function
        pos = np.arange(len(owner)) + (self.starts[cell] - first).repeat(counts)
        return owner, self.flat[pos], first


def cast_rays(
    xy: np.ndarray,
    heading: np.ndarray,
    layout: RayLayout,
    walls: WallIndex,
    *,
    robot_radius: float | None = None,
) -> np.ndarray:
    """Readings (N, 8) in [0, 1] for robots at `xy` (N, 2) heading along `heading` (N, 2).

    `heading` holds each robot's unit heading vector (cos h, sin h). Each (robot, nearby wall)
    pair is moved into the robot's frame, where every ray has a fixed origin ``Q`` and direction
    ``D``. For a wall ``A + s E``, ``t = ((A - Q) x E) / (D x E)`` and ``s = ((A - Q) x D) /
    (D x E)``: the ray hits when ``t >= 0`` and ``0 <= s <= 1``. Ray-disc (`robot_radius`
    given: a shared arena, where every robot is a disc of that radius the others see): with
    ``F = C - Q``, ``t = F.D - sqrt((F.D)^2 - F.F + r^2)``; a robot's own disc is skipped.
    Reading = ``clip((t - rim) / range, 0, 1)`` with the smallest hit ``t``.

    Plane vectors are complex numbers (x + iy): a rotation is one multiplication and the cross
    product ``u x v`` is ``Im(conj(u) v)``, which halves the number of numpy calls per tick.
    """
    z = np.ascontiguousarray(xy).view(np.complex128)[:, 0]
    turn_back = np.conj(np.ascontiguousarray(heading).view(np.complex128)[:, 0])
    owner, wall, first = walls.candidates(xy)
    back = turn_back[owner]
    a = (walls.start_c[wall] - z[owner]) * back  # wall start, robot frame
    e = walls.edge_c[wall] * back  # wall edge, robot frame
    _, conj_o, d, conj_d = layout.complex_columns
    x = np.conj(a) - conj_o  # (8, P): conj(A - Q)
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = (conj_d * e).imag  # D x E
        t = (x * e).imag / denom
        u = (x * d).imag / denom
        t[~(np.minimum(t, np.minimum(u, 1.0 - u)) >= 0.0)] = np.inf  # NaN counts as a miss
        dist = np.minimum.reduceat(t, first, axis=1).T  # (N, 8)
        if robot_radius is not None and len(xy) > 1:
            dist = np.minimum(dist, _disc_distances(xy, heading, layout, robot_radius))
    reading = (dist - layout.rim_units) * (1.0 / layout.range_units)
    return np.minimum(np.maximum(reading, 0.0, out=reading), 1.0, out=reading)


def _disc_distances(
    xy: np.ndarray, heading: np.ndarray, layout: RayLayout, radius: float
) -> np.ndarray:
    """Distance along every ray to the nearest other robot's disc: (N, 8).

    Only pairs of robots whose centres are within reach (2 radii + range) are tested; each pair
    is solved in the observing robot's frame, like the walls.
    """
    n = len(xy)
    z = np.ascontiguousarray(xy).view(np.complex128)[:, 0]
    reach = 2 * radius + layout.range_units
    close = np.abs(z[:, None] - z[None, :]) <= reach
    np.fill_diagonal(close, False)
    dist = np.full((n, N_RAYS), np.inf)
    if not close.any():
        return dist
    owner, other = np.nonzero(close)
    turn_back = np.conj(np.ascontiguousarray(heading).view(np.complex128)[owner, 0])
    c = (z[other] - z[owner]) * turn_back  # other robot's centre in the observer's frame
    o, _, _, conj_d = layout.complex_columns
    f = c - o  # (8, P): centre relative to each ray's origin
    b = (conj_d * f).real  # F . D
    disc = b * b - (f.real * f.real + f.imag * f.imag) + radius * radius
    with np.errstate(invalid="ignore"):
        t = b - np.sqrt(disc)
    t = np.where((disc >= 0.0) & (b >= 0.0), np.maximum(t, 0.0), np.inf)
    first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    dist[owner[first]] = np.minimum.reduceat(t, first, axis=1).T
    return dist
