"""Infra-red distance sensors: 8 rays per robot, cast for all robots in one compiled loop.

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

from dataclasses import dataclass

import numpy as np

from swarm_protocol.compiled import kernel
from world_server.arena import wall_gaps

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
        for name in ("origin", "direction", "rim_units"):  # what the kernel takes
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), float))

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
        self.params = params  # per wall: start A (x, y), edge E = B - A (x, y)
        self.inv_cell = 1.0 / float(cell_units)
        self.origin = np.array([bounds[0], bounds[1]], dtype=float)
        # one spare column and row: a robot on the bounds' far edge still has a cell
        self.cols = int(np.ceil((bounds[2] - bounds[0]) / cell_units)) + 1
        self.rows = int(np.ceil((bounds[3] - bounds[1]) / cell_units)) + 1
        self.x0, self.y0 = bounds[0], bounds[1]
        cx = self.x0 + (np.arange(self.cols) + 0.5) * cell_units
        cy = self.y0 + (np.arange(self.rows) + 0.5) * cell_units
        centres = np.stack(np.meshgrid(cx, cy), axis=-1).reshape(-1, 2)
        gap = wall_gaps(centres, w)
        near = gap <= reach_units + cell_units * np.sqrt(0.5) + 1e-6
        lists = [np.flatnonzero(row) if row.any() else np.array([n]) for row in near]
        self.counts = np.array([len(x) for x in lists], dtype=np.int64)
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]]).astype(np.int64)
        self.flat = np.concatenate(lists).astype(np.int64)
        self.kernel = _cast_kernel()  # compiled (or loaded) now, before the first tick


def cast_rays(
    xy: np.ndarray,
    heading: np.ndarray,
    layout: RayLayout,
    walls: WallIndex,
    *,
    robot_radius: float | None = None,
    active: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Readings (N, 8) in [0, 1] for robots at `xy` (N, 2) heading along `heading` (N, 2).

    `heading` holds each robot's unit heading vector (cos h, sin h). Each (robot, nearby wall)
    pair is moved into the robot's frame, where every ray has a fixed origin ``Q`` and direction
    ``D``. For a wall ``A + s E``, ``t = ((A - Q) x E) / (D x E)`` and ``s = ((A - Q) x D) /
    (D x E)``: the ray hits when ``t >= 0`` and ``0 <= s <= 1``. Ray-disc (`robot_radius`
    given: a shared arena, where every robot is a disc of that radius the others see): with
    ``F = C - Q``, ``t = F.D - sqrt((F.D)^2 - F.F + r^2)``; a robot's own disc is skipped, and
    only robots within reach (2 radii + range) are tried. Reading = ``clip((t - rim) / range,
    0, 1)`` with the smallest hit ``t``. Rows of robots not `active` are NaN.

    One compiled loop over robots (`_cast_kernel`), whose arithmetic is that of plane vectors
    as complex numbers (a rotation is one product, ``u x v`` is ``Im(conj(u) v)``) written out
    as plain products and sums in a fixed order: the same readings on any machine (the
    vectorised numpy cast it replaced relied on numpy's complex product, which fuses
    multiplies and adds where the CPU can, so its last bits depended on the machine).
    """
    n = len(xy)
    if out is None:
        out = np.empty((n, N_RAYS))
    if active is None:
        active = np.ones(n, dtype=bool)
    xy = np.array(xy, dtype=np.float64, order="C")  # the kernel's in-out positions: a copy
    walls.kernel(
        _NO_NATIVE, _NO_ORDER, xy, xy, xy, np.ascontiguousarray(heading, dtype=np.float64),
        np.empty(n), np.ascontiguousarray(active, dtype=np.bool_),
        *cast_constants(layout, walls, robot_radius=robot_radius), out,
    )  # fmt: skip
    return out


_NO_NATIVE = np.zeros(0)
_NO_ORDER = np.zeros(0, dtype=np.int64)


def cast_constants(
    layout: RayLayout, walls: WallIndex, *, robot_radius: float | None = None
) -> tuple:
    """The kernel's arguments that do not change from one tick to the next: the rays (8, 5)
    = cast origin x, y, direction x, y, rim distance; the walls; the cell index (C, 2) = first
    candidate, count; the scalars 1 / range, range, index origin x, y, 1 / cell, columns,
    disc radius (-1: robots do not see each other)."""
    rays = np.ascontiguousarray(
        np.column_stack([layout.origin, layout.direction, layout.rim_units]), dtype=np.float64
    )
    index = np.ascontiguousarray(np.column_stack([walls.starts, walls.counts]), dtype=np.int64)
    geometry = np.array(
        [1.0 / layout.range_units, layout.range_units, walls.origin[0], walls.origin[1],
         walls.inv_cell, walls.cols, -1.0 if robot_radius is None else float(robot_radius)]
    )  # fmt: skip
    return rays, walls.params, index, walls.flat, geometry


@kernel(
    "void(f8[::1], i8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], b1[::1],"
    " f8[:, ::1], f8[:, ::1], i8[:, ::1], i8[::1], f8[::1], f8[:, ::1])"
)
def _cast_kernel(
    native, order, offsets, old_xy, xy, heading, achieved, active, rays, params, index, flat,
    geometry, out,
):  # fmt: skip
    """`cast_rays`, robot by robot. A world's step hands in pymunk's positions (`native`, in
    pymunk's body `order`, less each robot's copy `offsets`): they become `xy` first, with the
    translation achieved, the displacement projected on the new heading (``Re(moved
    conj(h))``), removed robots' rows NaN. Without them (empty `native`), `xy` is read as is."""
    n = xy.shape[0]
    n_rays = rays.shape[0]
    if native.shape[0] > 0:
        for i in range(n):
            if not active[i]:
                xy[i, 0] = xy[i, 1] = achieved[i] = np.nan
        for k in range(order.shape[0]):
            i = order[k]
            x = native[2 * k] - offsets[i, 0]
            y = native[2 * k + 1] - offsets[i, 1]
            xy[i, 0] = x
            xy[i, 1] = y
            mr, mi = x - old_xy[i, 0], y - old_xy[i, 1]
            achieved[i] = mr * heading[i, 0] - mi * (-heading[i, 1])
    inv_range, range_units = geometry[0], geometry[1]
    x0, y0, inv_cell, cols, disc_radius = (
        geometry[2], geometry[3], geometry[4], int(geometry[5]), geometry[6]
    )  # fmt: skip
    reach = 2.0 * disc_radius + range_units
    for i in range(n):
        if not active[i]:
            for j in range(n_rays):
                out[i, j] = np.nan
            continue
        zx, zy = xy[i, 0], xy[i, 1]
        c, s = heading[i, 0], heading[i, 1]  # turning back is multiplying by (c, -s)
        for j in range(n_rays):
            out[i, j] = np.inf
        # clamped to the index: a robot outside the arena (placed there by a bad act) reads
        # the walls of the nearest cell instead of reading past the index's end
        col = min(max(int((zx - x0) * inv_cell), 0), cols - 1)
        row = min(max(int((zy - y0) * inv_cell), 0), index.shape[0] // cols - 1)
        cell = col + row * cols
        for k in range(index[cell, 0], index[cell, 0] + index[cell, 1]):
            w = flat[k]
            dr, di = params[w, 0] - zx, params[w, 1] - zy  # A - z
            ar, ai = dr * c - di * (-s), dr * (-s) + di * c  # (A - z) conj(h)
            er = params[w, 2] * c - params[w, 3] * (-s)  # E conj(h)
            ei = params[w, 2] * (-s) + params[w, 3] * c
            for j in range(n_rays):
                qr, qi = rays[j, 0], rays[j, 1]
                ur, ui = rays[j, 2], rays[j, 3]
                xr, xi = ar - qr, (-ai) - (-qi)  # conj(A - Q)
                denom = ur * ei + (-ui) * er  # D x E
                t = (xr * ei + xi * er) / denom
                u = (xr * ui + xi * ur) / denom
                if t >= 0.0 and u >= 0.0 and 1.0 - u >= 0.0 and t < out[i, j]:
                    out[i, j] = t
        if disc_radius >= 0.0:
            r2 = disc_radius * disc_radius
            for m in range(n):
                if m == i or not active[m]:
                    continue
                dx, dy = xy[m, 0] - zx, xy[m, 1] - zy
                if not np.hypot(dx, dy) <= reach:
                    continue
                cr, ci = dx * c - dy * (-s), dx * (-s) + dy * c  # its centre, our frame
                for j in range(n_rays):
                    fr, fi = cr - rays[j, 0], ci - rays[j, 1]
                    b = rays[j, 2] * fr - (-rays[j, 3]) * fi  # F . D
                    disc = b * b - (fr * fr + fi * fi) + r2
                    if disc >= 0.0 and b >= 0.0:
                        t = max(b - np.sqrt(disc), 0.0)
                        if t < out[i, j]:
                            out[i, j] = t
        for j in range(n_rays):
            reading = (out[i, j] - rays[j, 4]) * inv_range
            out[i, j] = min(max(reading, 0.0), 1.0)
