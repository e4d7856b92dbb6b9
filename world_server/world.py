"""The World: an arena, its robots' bodies (pymunk) and their IR sensors, stepped together.

Update order of one step (the only place it is written):

1. Commands (translation in units/step, rotation in degrees/step) are clipped to the robot's
   limits; a non-finite command counts as zero.
2. Every heading turns by its rotation (headings are kept in [0, 2 pi)). A frictionless disc
   is never stopped from turning, so the rotation achieved is the rotation commanded.
3. pymunk moves every robot by its translation along the new heading and resolves the
   contacts with walls (and, in a shared arena, with the other robots). Under ``[world.physics]
   contact = "stop"`` a move whose end would overlap a wall (or, in a shared arena, another
   robot where it stands), and bring the robot closer to it, is undone first: that robot's
   velocity is zero and it stays where it was (it still turns).
4. The translation achieved is the displacement projected on the new heading (a robot that
   drives into a wall achieves less, a robot sliding along it achieves the along-heading part).
5. The rays are cast from the new poses: these readings are what the robot senses next.

Positions are local arena coordinates whatever the mode (see `physics` for the isolated
copies). No zenoh here: `node` is the shell that serves a World over the network.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from swarm_protocol.compiled import direct, kernel
from swarm_protocol.robot import RobotConfig
from world_server.arena import Arena, load_arena, wall_gaps
from world_server.config import Mode, PhysicsConfig, WorldConfig
from world_server.physics import Physics
from world_server.physics import _step as _physics_step
from world_server.sensors import (
    RayLayout,
    SensorConfig,
    WallIndex,
    _cast_kernel,
    cast_constants,
    cast_rays,
)

_RAD = np.pi / 180.0
_TWO_PI = 2.0 * np.pi
_F8 = np.dtype(np.float64)


class StepResult(NamedTuple):
    """What one step did, per robot index (rows of removed robots are NaN). A named tuple:
    one is made every step."""

    readings: np.ndarray  # (N, 8) in [0, 1]
    translation_units: np.ndarray  # (N,) achieved along the heading
    rotation_deg: np.ndarray  # (N,) achieved
    xy: np.ndarray  # (N, 2) new positions
    heading_rad: np.ndarray  # (N,) new headings in [0, 2 pi)


class World:
    """Robots in one arena, isolated from each other or sharing it (`mode`)."""

    def __init__(
        self,
        arena: Arena | str,
        *,
        mode: Mode = "isolated",
        robot: RobotConfig | None = None,
        sensors: SensorConfig | None = None,
        physics: PhysicsConfig | None = None,
    ) -> None:
        self.arena = load_arena(arena) if isinstance(arena, str) else arena
        self.mode = mode
        self.robot = robot or RobotConfig()
        self.sensor_config = sensors or SensorConfig()
        self.physics = Physics(self.arena, self.robot.radius_units, mode=mode, config=physics)
        self.layout = RayLayout.build(self.robot.radius_units, self.sensor_config)
        self.walls = WallIndex(
            self.arena.walls,
            self.arena.bounds,
            self.robot.radius_units + self.sensor_config.range_units,
        )
        self._start_heading = np.radians(self.arena.start_heading_deg)
        self._start_xy = (
            start_layout(self.arena, self.robot.radius_units)
            if mode == "shared"
            else np.array([self.arena.start_xy])
        )
        self.xy = np.zeros((0, 2))
        self.heading_rad = np.zeros(0)
        self._start_slot: dict[int, int] = {}
        self._limits = np.array([self.robot.max_translation_units, self.robot.max_rotation_deg])
        self._heading_vec = np.zeros((0, 2))
        self._trans = np.zeros(0)
        # compiled (or loaded) now, before the first tick
        self._before, self._after, self._step = _before(), self.walls.kernel, _step()
        # `step` makes every argument of `_step` itself, of its signature's types: called
        # without numba's dispatch, 1.15 us of a one-robot step's 8.55 (compiled.direct)
        self._step_direct = direct(self._step)
        self._stop = _stop_on_contact() if self.physics.config.contact == "stop" else None
        self._cast_args: tuple | None = None

    @classmethod
    def from_config(cls, config: WorldConfig, robot: RobotConfig | None = None) -> World:
        return cls(
            config.arena,
            mode=config.mode,
            robot=robot,
            sensors=config.sensors,
            physics=config.physics,
        )

    def sibling(self) -> World:
        """An empty World of the same arena and settings (the arena is shared, not reloaded)."""
        return World(
            self.arena,
            mode=self.mode,
            robot=self.robot,
            sensors=self.sensor_config,
            physics=self.physics.config,
        )

    # -- membership ----------------------------------------------------------------------
    @property
    def capacity(self) -> int:
        return self.physics.capacity

    @property
    def active(self) -> np.ndarray:
        return self.physics.active

    def start_pose(self, idx: int) -> tuple[np.ndarray, float]:
        """Start position and heading of robot `idx` (distinct per robot in a shared arena)."""
        if self.mode == "isolated":
            return self._start_xy[0], self._start_heading
        slot = self._start_slot.get(idx, idx)
        if slot >= len(self._start_xy):
            raise ValueError(
                f"the {self.arena.name} arena has room for "
                f"{len(self._start_xy)} robots at its start, not {slot + 1}"
            )
        return self._start_xy[slot], self._start_heading

    def add_robot(self, *, start_slot: int | None = None, index: int | None = None) -> int:
        """Add a robot at its start pose; returns its index (`index` if given: it must be
        free). In a shared arena `start_slot` picks its start position (by default its
        index), so a networked robot can keep the same start whatever the order robots join
        in."""
        idx = self.physics.next_index() if index is None else index
        if index is not None and index < len(self.xy) and not np.isnan(self.xy[index, 0]):
            raise ValueError(f"robot index {index} is taken")
        if start_slot is not None:
            self._start_slot[idx] = start_slot
        xy, heading = self.start_pose(idx)
        got = self.physics.add_robot(tuple(xy), index=idx)
        assert got == idx
        if idx >= len(self.xy):
            self.xy = np.vstack([self.xy, np.full((idx + 1 - len(self.xy), 2), np.nan)])
        self._set_heading(idx, heading)
        self.xy[idx] = xy
        return idx

    def add_robots(self, n: int) -> np.ndarray:
        return np.array([self.add_robot() for _ in range(n)], dtype=np.int64)

    def remove_robot(self, idx: int) -> None:
        self.physics.remove_robot(idx)
        self.xy[idx] = np.nan
        self.heading_rad[idx] = np.nan
        self._heading_vec[idx] = np.nan

    def reset(self, indices: np.ndarray | list[int] | None = None) -> None:
        """Put robots (all active ones by default) back at their start poses, at rest."""
        idx = np.flatnonzero(self.active) if indices is None else np.asarray(indices, int)
        if len(idx) == 0:
            return
        poses = [self.start_pose(int(i)) for i in idx]
        xy = np.array([p[0] for p in poses])
        self.physics.place(idx, xy)
        self.xy = self.xy.copy()  # a StepResult handed out earlier must not change
        self.xy[idx] = xy
        self._set_heading(idx, np.array([p[1] for p in poses]))

    def place(
        self, indices: np.ndarray | list[int], xy: np.ndarray, heading_rad: np.ndarray
    ) -> None:
        """Put robots at given poses, at rest (resuming an embodied run)."""
        idx = np.asarray(indices, dtype=np.int64)
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        self.physics.place(idx, xy)
        self.xy = self.xy.copy()
        self.xy[idx] = xy
        self._set_heading(idx, np.asarray(heading_rad, dtype=float))

    def _set_heading(self, idx: int | np.ndarray, heading_rad: float | np.ndarray) -> None:
        n = self.capacity
        if len(self.heading_rad) < n:
            grow = n - len(self.heading_rad)
            self.heading_rad = np.concatenate([self.heading_rad, np.full(grow, np.nan)])
            self._heading_vec = np.vstack([self._heading_vec, np.full((grow, 2), np.nan)])
            self._trans = np.zeros(n)
        h = np.remainder(heading_rad, _TWO_PI)
        self.heading_rad = self.heading_rad.copy()
        self._heading_vec = self._heading_vec.copy()
        self.heading_rad[idx] = h
        self._heading_vec[idx, 0] = np.cos(h)
        self._heading_vec[idx, 1] = np.sin(h)

    # -- stepping ------------------------------------------------------------------------
    def sense(self) -> np.ndarray:
        """Readings (N, 8) of the current poses (NaN rows for removed robots)."""
        return self._cast(self.xy, self._heading_vec, np.empty((self.capacity, 8)))

    def step(self, commands: np.ndarray) -> StepResult:
        """Apply `commands` (N, 2) = (translation units/step, rotation deg/step) to every robot.

        Compiled loops around pymunk's step: `_before` (steps 1-2 and the velocities) and the
        ray cast (`sensors`), which first takes pymunk's positions (step 4). When nothing came,
        went or was placed since the last step (``physics.ready``) they and pymunk's step are
        one kernel, `_step`; else pymunk's own step does its bookkeeping between them. The
        arrays of the result are the step's own (a later step, reset or placement leaves them
        as they are).
        """
        n = self.capacity
        phys = self.physics
        cmd = commands
        # what the kernel's signature says (it is called unchecked): a C-contiguous, aligned,
        # writable (numpy's `carray` flag) native float64 array, else a copy. `is`, not `==`
        # (60 ns less): numpy's native float64 dtype is one object; one of another byte
        # order is not, and is converted
        if type(cmd) is not np.ndarray or cmd.dtype is not _F8 or not cmd.flags.carray:
            cmd = np.array(commands, dtype=np.float64, order="C")
        if cmd.shape != (n, 2):
            cmd = cmd.reshape(n, 2)
        phys.sync()
        heading, rot = np.empty(n), np.empty(n)
        xy, achieved, readings = np.empty((n, 2)), np.empty(n), np.empty((n, 8))
        if phys.ready:  # the whole step in one kernel
            args = self.step_args(cmd, heading, rot, xy, achieved, readings)
            parked, where = self._step_direct(*args)
            native = phys.stepped(parked, where, args[-3])
            if where != args[-2]:  # pymunk's buffer moved: the cast is left to do
                self.cast_after(native, self.xy, xy, achieved, readings)
        else:
            self._before(
                cmd, self._limits, phys.active_mask, self.heading_rad, heading,
                self._heading_vec, rot, self._trans, phys.velocity_array, phys.order_array,
            )  # fmt: skip
            if self._stop is not None:
                _, params, index, flat, geometry = self._cast_constants
                self._stop(
                    self.xy, self._heading_vec, self._trans, phys.active_mask,
                    phys.velocity_array, phys.order_array, self.robot.radius_units,
                    self.mode == "shared", params, index, flat, geometry,
                )  # fmt: skip
            self.cast_after(phys.advance(), self.xy, xy, achieved, readings)
        self.xy, self.heading_rad = xy, heading
        return StepResult(readings, achieved, rot, xy, heading)

    def cast_after(
        self, native: np.ndarray, old_xy: np.ndarray, xy: np.ndarray, achieved: np.ndarray,
        readings: np.ndarray,
    ) -> None:  # fmt: skip
        """Steps 4-5 after pymunk's step (its positions `native`, in its body order): the
        positions into `xy`, the translation achieved since `old_xy` into `achieved`, the
        readings from the new poses (the heading vectors turned by the step) into `readings`."""
        phys = self.physics
        self._after(
            native, phys.order_array, phys.offsets, old_xy, xy, self._heading_vec, achieved,
            phys.active_mask, *self._cast_constants, readings,
        )  # fmt: skip

    def step_args(
        self, commands: np.ndarray, heading: np.ndarray, rot: np.ndarray, xy: np.ndarray,
        achieved: np.ndarray, readings: np.ndarray,
    ) -> tuple:  # fmt: skip
        """`_step`'s arguments for a step of `commands` (C-contiguous float64 (N, 2)) into the
        arrays given, when ``physics.ready``: what a larger kernel that steps the world calls
        it with (the in-process runner's). From ``self.xy`` and ``self.heading_rad``."""
        phys = self.physics
        rays, params, index, flat, geometry = self._cast_constants
        return (
            commands, self._limits, phys.active_mask, self.heading_rad, heading,
            self._heading_vec, rot, self._trans, self._stop is not None, self.xy, xy,
            achieved, self.robot.radius_units, self.mode == "shared", rays, params, index,
            flat, geometry, readings, *phys.step_args(),
        )  # fmt: skip

    @property
    def heading_vec(self) -> np.ndarray:
        """Unit heading vectors (N, 2): (cos h, sin h)."""
        return self._heading_vec

    def _cast(self, xy: np.ndarray, heading_vec: np.ndarray, out: np.ndarray) -> np.ndarray:
        self.physics.sync()
        radius = self.robot.radius_units if self.mode == "shared" else None
        return cast_rays(
            xy, heading_vec, self.layout, self.walls, robot_radius=radius,
            active=self.physics.active_mask, out=out,
        )  # fmt: skip

    @property
    def _cast_constants(self) -> tuple:
        """What `cast_rays` hands its kernel besides poses, for the step's direct call."""
        if self._cast_args is None:
            radius = self.robot.radius_units if self.mode == "shared" else None
            self._cast_args = cast_constants(self.layout, self.walls, robot_radius=radius)
        return self._cast_args


@kernel("void(f8[:, ::1], f8[::1], b1[::1], f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1],"
        " f8[::1], i8[::1])")  # fmt: skip
def _before(commands, limits, active, heading_in, heading, vec, rot, trans, velocity, order):
    """Steps 1 and 2 of the update order, and the velocities pymunk moves the robots by
    (in pymunk's body order): commands clipped (a non-finite one counts as zero), headings
    turned, unit heading vectors, velocity = heading vector x translation."""
    for i in range(commands.shape[0]):
        if not active[i]:
            heading[i] = vec[i, 0] = vec[i, 1] = rot[i] = np.nan
            trans[i] = 0.0
            continue
        t, r = commands[i, 0], commands[i, 1]
        if not np.isfinite(t):
            t = 0.0
        if not np.isfinite(r):
            r = 0.0
        t = min(max(t, -limits[0]), limits[0])
        r = min(max(r, -limits[1]), limits[1])
        h = np.remainder(heading_in[i] + r * _RAD, _TWO_PI)
        heading[i] = h
        vec[i, 0] = np.cos(h)
        vec[i, 1] = np.sin(h)
        rot[i] = r
        trans[i] = t
    for k in range(order.shape[0]):
        i = order[k]
        velocity[2 * k] = vec[i, 0] * trans[i]
        velocity[2 * k + 1] = vec[i, 1] * trans[i]


@kernel("void(f8[:, ::1], f8[:, ::1], f8[::1], b1[::1], f8[::1], i8[::1], f8, b1, f8[:, ::1],"
        " i8[:, ::1], i8[::1], f8[::1])")  # fmt: skip
def _stop_on_contact(
    xy, vec, trans, active, velocity, order, radius, robots, params, index, flat, geometry
):  # fmt: skip
    """The stop-on-contact model (Roborobo's): a robot whose move would end overlapping a wall
    (centre nearer than `radius` to it) or, with `robots`, another robot where it stands
    (centres nearer than 2 `radius`), and nearer to it than now, does not move this step: its
    translation and its velocity (in pymunk's body `order`) are zero. A robot already touching
    a wall may still move away from it. The candidate walls are the ray cast's cell index of
    where the move ends (`cast_constants`), which holds every wall within the robot's reach."""
    x0, y0, inv_cell, cols = geometry[2], geometry[3], geometry[4], int(geometry[5])
    rows = index.shape[0] // cols
    r2, d2 = radius * radius, 4.0 * radius * radius
    n = xy.shape[0]
    for i in range(n):
        if not active[i] or trans[i] == 0.0:
            continue
        ox, oy = xy[i, 0], xy[i, 1]
        tx, ty = ox + vec[i, 0] * trans[i], oy + vec[i, 1] * trans[i]
        blocked = False
        col = min(max(int((tx - x0) * inv_cell), 0), cols - 1)
        row = min(max(int((ty - y0) * inv_cell), 0), rows - 1)
        cell = col + row * cols
        for k in range(index[cell, 0], index[cell, 0] + index[cell, 1]):
            w = flat[k]
            ax, ay, ex, ey = params[w, 0], params[w, 1], params[w, 2], params[w, 3]
            ee = ex * ex + ey * ey
            if ee == 0.0:
                continue  # the index's far, zero-length filler
            u = min(max(((tx - ax) * ex + (ty - ay) * ey) / ee, 0.0), 1.0)
            gx, gy = tx - (ax + u * ex), ty - (ay + u * ey)
            new = gx * gx + gy * gy
            if new < r2:
                u = min(max(((ox - ax) * ex + (oy - ay) * ey) / ee, 0.0), 1.0)
                hx, hy = ox - (ax + u * ex), oy - (ay + u * ey)
                if new < hx * hx + hy * hy:
                    blocked = True
                    break
        if robots and not blocked:
            for m in range(n):
                if m == i or not active[m]:
                    continue
                gx, gy = tx - xy[m, 0], ty - xy[m, 1]
                new = gx * gx + gy * gy
                hx, hy = ox - xy[m, 0], oy - xy[m, 1]
                if new < d2 and new < hx * hx + hy * hy:
                    blocked = True
                    break
        if blocked:
            trans[i] = 0.0  # the others are tested against where this one stands: no order
    for k in range(order.shape[0]):
        i = order[k]
        if trans[i] == 0.0:
            velocity[2 * k] = 0.0
            velocity[2 * k + 1] = 0.0


def start_layout(arena: Arena, radius_units: float, clearance_units: float = 1.0) -> np.ndarray:
    """Distinct non-overlapping start positions around the arena's start point, nearest first.

    A hexagonal lattice of pitch ``2 * radius + clearance`` centred on the start point, kept
    where a disc fits inside the outer wall at least `clearance` away from every wall.
    """
    pitch = 2 * radius_units + clearance_units
    x0, y0, x1, y1 = arena.bounds
    sx, sy = arena.start_xy
    n = int(np.ceil(max(x1 - x0, y1 - y0) / pitch)) + 2
    rows, cols = np.mgrid[-n : n + 1, -n : n + 1]
    pts = np.stack(
        [sx + (cols + 0.5 * (rows % 2)) * pitch, sy + rows * pitch * np.sqrt(3) / 2], axis=-1
    ).reshape(-1, 2)
    pts = pts[(pts[:, 0] > x0) & (pts[:, 0] < x1) & (pts[:, 1] > y0) & (pts[:, 1] < y1)]
    pts = pts[arena.contains(pts)]
    gap = wall_gaps(pts, arena.walls).min(axis=1)
    pts = pts[gap >= radius_units + clearance_units]
    order = np.lexsort((pts[:, 0], pts[:, 1], np.hypot(pts[:, 0] - sx, pts[:, 1] - sy)))
    start = np.array([[sx, sy]])
    return np.concatenate([start, pts[order][1:]]) if len(pts) else start


# the compiled callees, which `kernel` puts here when `_step` is compiled
before = stop_on_contact = cast = physics_step = None


@kernel(
    "UniTuple(i8, 2)(f8[:, ::1], f8[::1], b1[::1], f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1],"
    " b1, f8[:, ::1], f8[:, ::1], f8[::1], f8, b1, f8[:, ::1], f8[:, ::1], i8[:, ::1], i8[::1],"
    " f8[::1], f8[:, ::1], i8[::1], f8[::1], i8[::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1],"
    " f8, i8, i8[::1], b1[::1], i8[::1], b1, i8, i8)",
    calls={
        "before": _before, "stop_on_contact": _stop_on_contact, "cast": _cast_kernel,
        "physics_step": _physics_step,
    },
)  # fmt: skip
def _step(
    commands, limits, active, heading_in, heading, vec, rot, trans, stop, xy_in, xy, achieved,
    radius, shared, rays, params, index, flat, geometry, readings, table, native, order,
    offsets, velocity, clearance, frame, reach, needed, streak, parked, shapes, park, where,
    steps,
):  # fmt: skip
    """`World.step` in one kernel (`World.step_args`): steps 1-2 and the velocities
    (`_before`), the stop-on-contact model (with `stop`), pymunk's step (`physics._step`),
    then the positions and the ray cast (`sensors`), into `xy`, `achieved` and `readings`,
    unless pymunk's buffer moved (the second value returned is not `where`: the caller casts).
    Returns (how many robots were parked, where pymunk's positions are)."""
    before(commands, limits, active, heading_in, heading, vec, rot, trans, velocity, order)
    if stop:
        stop_on_contact(
            xy_in, vec, trans, active, velocity, order, radius, shared, params, index, flat,
            geometry,
        )  # fmt: skip
    count, now = physics_step(
        table, native, order, offsets, velocity, clearance, frame, reach, needed, streak,
        parked, shapes, park, where, steps,
    )  # fmt: skip
    if now == where:
        cast(native, order, offsets, xy_in, xy, vec, achieved, active, rays, params, index,
             flat, geometry, readings)  # fmt: skip
    return count, now
