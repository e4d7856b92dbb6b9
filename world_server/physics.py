"""Disc robots in pymunk: one space for all robots, contacts resolved by pymunk.

Modes
-----
``shared``: every robot lives in one copy of the arena and collides with the others.
``isolated``: every robot gets its own copy of the arena's walls, placed side by side in one
space, so robots never touch (the paper's independent runs). pymunk uses a spatial hash whose
cell is exactly one copy: a robot's broad phase only ever meets its own walls, so the cost of
a step grows linearly with the number of robots even when 1000 of them sit on the start point.

Bit-for-bit independence
------------------------
An isolated robot's trajectory must not depend on how many other robots share the space or in
which copy it sits. Every copy therefore lies in the same binade of float64, [2**20, 2**21),
at offsets that are multiples of a power-of-two pitch: adding or removing such an offset is
exact, and every rounding pymunk does on absolute coordinates is the same rounding in every
copy. Positions handed in and out of `Physics` are local arena coordinates. (The price is a
resolution of 2**-32 units, about 2e-10, far below anything the robots can sense.)

One control step is 1 + ``settle_steps`` pymunk steps of dt = 1. The first moves each robot
with its command velocity and finds the contacts; with damping 0, pymunk then solves the
contacts from rest, so the settle steps only apply position corrections. One correction
resolves a push into a flat wall, not a push across an acute corner or a robot squeezed
between a wall and another robot. Measured over 120,000 full-speed robot-steps per setting in
both mazes, worst wall overlap after 1, 2, 3 corrections: 0.49, 0.066, 0.025 units (isolated);
in a shared arena 0.49 and 0.038 units after 2 and 3, and robots overlapping each other by
0.82 and 0.31. Hence the defaults: 2 settle steps in isolated mode, 3 in a shared arena. Every robot
gets the same number of steps, so no robot's motion depends on another's contacts.
Friction and elasticity are zero and the moment of inertia infinite: contacts never rotate
a robot, they only stop or slide it.

Parked robots
-------------
In an isolated arena, a robot that cannot touch a wall in this control step, and has not
touched one for the steps before it, has its disc taken out of pymunk's space for the step
("parked"); its body stays and pymunk moves it as before, so its position is the same number.
Such a robot has no contact for chipmunk to find, and no cached one to warm-start from (a
contact is kept `collision_persistence` pymunk steps after it ends, and is only ever made by
overlapping discs): without its disc it skips the broad phase, which is most of what pymunk
spends on it. "Cannot touch" is a bound: the wall clearance of its grid cell (a lower bound of
the distance from any point of the cell to the nearest wall, `_clearance_grid`) exceeds its
radius plus the distance it moves. In the hard maze about 60% of the pipeline's robot-steps
are parked. A shared arena parks nobody (robots touch each other), nor a space of fewer than
`_PARK_FROM_ROBOTS` robots.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pymunk.batch as pb

from swarm_protocol.compiled import kernel
from world_server.arena import Arena, wall_gaps
from world_server.config import Mode, PhysicsConfig

_BINADE = 2.0**20  # every coordinate pymunk sees lies in [2**20, 2**21)
_MARGIN_UNITS = 64.0
PARK = True  # isolated arenas park robots far from every wall (`Physics.park` turns it off)
_CLEARANCE_CELL_UNITS = 1.0
_REACH_SLACK_UNITS = 1e-3  # over the bound's own rounding (coordinates resolve to 2**-32)
# below this many robots in a space the parking kernel's call costs more than it saves
# (`bench_world`, isolated, one core, 2026-12-18: -10% at N = 1, -2 to -6% at 4, +8% at 8)
_PARK_FROM_ROBOTS = 8


class Physics:
    """Robots as pymunk discs. Robots are addressed by index ``0 .. capacity-1``."""

    def __init__(
        self, arena: Arena, radius_units: float, *, mode: Mode, config: PhysicsConfig | None = None
    ) -> None:
        if mode not in ("isolated", "shared"):
            raise ValueError(f"mode must be 'isolated' or 'shared', got {mode!r}")
        self.arena = arena
        self.mode = mode
        self.radius = float(radius_units)
        self.config = config or PhysicsConfig()
        x0, y0, x1, y1 = arena.bounds
        span = max(x1 - x0, y1 - y0) + 2 * (self.radius + _MARGIN_UNITS)
        self.pitch = float(2 ** math.ceil(math.log2(span)))
        self.columns = int(_BINADE // self.pitch)
        self._shift = np.array(
            [
                math.ceil(_MARGIN_UNITS + self.radius - x0),
                math.ceil(_MARGIN_UNITS + self.radius - y0),
            ],
            dtype=float,
        )
        self.space = pymunk.Space()
        self.space.iterations = self.config.solver_iterations
        self.space.collision_slop = self.config.collision_slop_units
        self.space.collision_bias = 0.0  # correct the whole overlap in the settle step
        self.space.damping = 0.0  # velocities end every pymunk step at rest: see `step`
        self._settle_steps = (
            self.config.settle_steps_isolated
            if mode == "isolated"
            else self.config.settle_steps_shared
        )
        self._hash_cells = 0
        self._segments: list[pymunk.Segment] = []
        self._copies: list[bool] = []  # copy index -> in use
        self._bodies: list[pymunk.Body | None] = []
        self._offsets = np.zeros((0, 2))
        self._copy_of: list[int] = []
        self._order = np.zeros(0, dtype=np.int64)  # native body order -> robot index
        self._vel_buf = pb.Buffer()
        self._vel = np.zeros(0)
        self._active = self._active_mask = np.zeros(0, dtype=bool)
        self._stale = False  # robots came or went: native order and buffers to rebuild
        self._touched = True  # bodies or shapes added or removed since the last step
        # compiled (or loaded) now, before the first tick
        self._advance, self._step = _advance(), _step()
        # parking (see the module's docstring): per robot index, its disc out of the space, how
        # many control steps in a row it has been out of reach, its cpShape; pymunk's positions
        # after the last step (native order), None after robots came or went
        self.park = mode == "isolated" and PARK
        self.parked_steps = 0  # robot-steps parked so far (benchmarks, tests)
        self._parked_now = 0  # discs out of the space now
        self._clearance, self._frame = np.zeros((0, 0)), np.zeros(3)
        # steps out of reach before parking: the contacts pymunk keeps have expired
        self._needed = math.ceil(self.space.collision_persistence / (1 + self._settle_steps))
        if self.park:
            self._clearance, self._frame = _clearance_grid(arena, _CLEARANCE_CELL_UNITS)
        self._parked = np.zeros(0, dtype=bool)
        self._streak = np.zeros(0, dtype=np.int64)
        self._shapes = np.zeros(0, dtype=np.int64)
        self._last: np.ndarray | None = None
        if mode == "shared":
            self._add_copy()

    # -- robots -------------------------------------------------------------------------
    @property
    def capacity(self) -> int:
        return len(self._bodies)

    @property
    def active(self) -> np.ndarray:
        """Which robot indices hold a robot (a read-only view)."""
        self._sync()
        return self._active

    def next_index(self) -> int:
        """The index the next `add_robot` gets: the first freed one, else a new one."""
        try:
            return self._bodies.index(None)
        except ValueError:
            return len(self._bodies)

    def add_robot(self, xy: tuple[float, float], *, index: int | None = None) -> int:
        """Add a robot at local position `xy`; returns its index: `index` if given (it must
        be free), else the first freed one, else a new one."""
        if index is None:
            idx = self.next_index()
        elif index < len(self._bodies) and self._bodies[index] is not None:
            raise ValueError(f"robot index {index} is taken")
        else:
            idx = index
        if idx >= len(self._bodies):
            grow = idx + 1 - len(self._bodies)
            self._bodies += [None] * grow
            self._copy_of += [-1] * grow
            self._offsets = np.vstack([self._offsets, np.zeros((grow, 2))])
        copy = 0 if self.mode == "shared" else self._free_copy()
        self._copy_of[idx] = copy
        self._offsets[idx] = self._copy_offset(copy)
        self._spawn(idx, xy)
        self._stale = True
        return idx

    def remove_robot(self, idx: int) -> None:
        self._despawn(idx)
        if self.mode == "isolated":
            self._copies[self._copy_of[idx]] = False
        self._copy_of[idx] = -1
        self._stale = True

    def place(self, indices: np.ndarray | list[int], xy: np.ndarray) -> None:
        """Put robots `indices` at local positions `xy` (k, 2), at rest.

        A placed robot keeps its pymunk body and disc, in chipmunk's state of a body just
        added, so it moves exactly as a robot just added there: its disc leaves the space and
        comes back (chipmunk drops every contact it cached for the disc, as for a new one),
        ``cpBodyUpdatePosition`` with dt = 0 clears the position correction the solver left
        in the body (``v_bias``, ``w_bias``; the position stays the same number), and it is
        put down at rest. Its angle, spin and force are zero already: its moment of inertia
        is infinite and nothing pushes it. pymunk's own objects are not touched (the discs go
        out and in as parking moves them), so its bookkeeping and the body order stay, and
        nothing is rebuilt: a new body and disc through pymunk, and the order made again,
        took 73 us a robot at an evaluation end, a fifth of its cost at 1,024 runs.
        """
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        # the step after a placement is pymunk's own (`advance`), which parks nobody: every
        # disc must be in the space for it
        self._unpark_all()
        lib, space = pb.lib, self.space._space
        synced = len(self._streak) == len(self._bodies)
        for idx, p in zip(indices, xy, strict=True):
            i = int(idx)
            (shape,) = self._require(i).shapes
            body = self._bodies[i]._body
            lib.cpSpaceRemoveShape(space, shape._shape)
            lib.cpBodyUpdatePosition(body, 0.0)
            lib.cpBodySetVelocity(body, (0.0, 0.0))
            lib.cpBodySetPosition(body, tuple(self._offsets[i] + p))
            lib.cpSpaceAddShape(space, shape._shape)
            if synced:
                self._streak[i] = 0
        self._last = None  # its positions before the next step are pymunk's to tell

    def positions(self) -> np.ndarray:
        """Local positions (capacity, 2); removed robots read NaN."""
        self._sync()
        native = self._get_positions()[: len(self._order)]
        if self._identity:
            return native - self._offsets  # a fresh C-contiguous (N, 2) array
        out = np.full((self.capacity, 2), np.nan)
        out[self._order] = native - self._offsets[self._order]
        return out

    def step(self, velocity: np.ndarray) -> np.ndarray:
        """Move every robot by `velocity` (capacity, 2) units/step; returns local positions."""
        self._sync()
        n = len(self._order)
        vel = self._vel.reshape(-1, 2)
        vel[:n] = velocity if self._identity else velocity[self._order]
        self.advance()
        return self.positions()

    # -- the per-tick path: buffers a compiled loop fills and reads (`World.step`) ---------------
    def sync(self) -> None:
        """Bring the buffers below up to date with robots added or removed since."""
        if self._stale:
            self._reorder()
            self._stale = False

    @property
    def active_mask(self) -> np.ndarray:
        """`active` as the writable array compiled loops take (they only read it); after
        `sync`."""
        return self._active_mask

    @property
    def order_array(self) -> np.ndarray:
        """`order` without the sync (after `sync`)."""
        return self._order

    @property
    def velocity_array(self) -> np.ndarray:
        """`velocity_buffer` without the sync (after `sync`)."""
        return self._vel

    @property
    def order(self) -> np.ndarray:
        """The robot index of each of pymunk's bodies, in pymunk's own order."""
        self._sync()
        return self._order

    @property
    def offsets(self) -> np.ndarray:
        """Each robot's arena copy offset (capacity, 2): local = pymunk's - offset."""
        return self._offsets

    @property
    def velocity_buffer(self) -> np.ndarray:
        """Velocities (x, y) of pymunk's bodies in its own order, flat: what `advance` sets."""
        self._sync()
        return self._vel

    def advance(self) -> np.ndarray:
        """Set the velocities of `velocity_buffer`, step, and return pymunk's positions in its
        own body order, flat (a view of pymunk's buffer, valid until the next call).

        One kernel (`_advance`) sets the velocities, steps and gets the positions, calling
        chipmunk's functions itself: through cffi, the five calls of a step of one robot cost
        more than chipmunk's work in them. What `Space.step` does besides ``cpSpaceStep`` is
        empty here (nothing added or removed since its last call, no collision handler or
        callback installed), except after robots came or went: that step is pymunk's own.
        """
        if self._stale:
            self.sync()
        if not self.ready:  # pymunk's bookkeeping: new bodies' checks, removed shapes released
            steps = 1 + self._settle_steps
            self._advance(self._native, 0, True)  # the velocities only
            self.space.step(1.0)
            self._touched = False
            self._last = self._get_call.view(self._advance(self._native, steps - 1, False))
            return self._last
        args = self.step_args()
        return self.stepped(*self._step(*args), args[-3])

    # -- the compiled step: `advance` when nothing came or went, in one kernel that a larger
    # one can call (`World.step`, the in-process runner's stretches of ticks)
    @property
    def ready(self) -> bool:
        """Whether the next `advance` is `_step` alone: nothing added, removed or placed since
        the last step (pymunk's own step does the bookkeeping of such changes), and pymunk's
        positions after it known."""
        return not self._stale and not self._touched and self._last is not None

    def step_args(self) -> tuple:
        """`_step`'s arguments for the next step (when `ready`): the native table, pymunk's
        positions now (the array its positions after the step will be in, unless pymunk's
        buffer moves: its address is the last but two), whether to park, and the parking
        state."""
        park = self.park and len(self._order) >= _PARK_FROM_ROBOTS
        last = self._last
        return (
            self._native, last, self._order, self._offsets, self._vel, self._clearance,
            self._frame, self.radius + _REACH_SLACK_UNITS, self._needed, self._streak,
            self._parked, self._shapes, park, self._get_call.where, 1 + self._settle_steps,
        )  # fmt: skip

    def stepped(
        self, parked: int, where: int, park: bool, parked_steps: int | None = None
    ) -> np.ndarray:
        """After `_step` (with `park`, which parked `parked` discs, and `parked_steps`
        robot-steps in all if it stepped more than once; pymunk's buffer now at `where`):
        pymunk's positions, in its body order (as `advance`)."""
        if park:
            self._parked_now = parked
            self.parked_steps += parked if parked_steps is None else parked_steps
        self._last = self._get_call.view(where)
        return self._last

    def _unpark_all(self) -> None:
        """Every parked disc back in the space, before pymunk's own calls add or remove anything
        (they must find the space as they left it), and before the step after a `place`,
        which is pymunk's own and parks nobody. Streaks start again at `_reorder`, which
        follows every change of pymunk's; after a `place`, the placed robots' only."""
        if self._parked_now:
            space = self.space._space
            for idx in np.flatnonzero(self._parked):
                pb.lib.cpSpaceAddShape(space, next(iter(self._bodies[idx].shapes))._shape)
            self._parked[:] = False
            self._parked_now = 0

    # -- internals ----------------------------------------------------------------------
    def _spawn(self, idx: int, xy: np.ndarray | tuple[float, float]) -> None:
        self._unpark_all()
        body = pymunk.Body(1.0, math.inf)
        body.position = tuple(self._offsets[idx] + np.asarray(xy, dtype=float))
        shape = pymunk.Circle(body, self.radius)
        shape.friction = 0.0
        shape.elasticity = 0.0
        self.space.add(body, shape)
        self._touched = True
        self._bodies[idx] = body

    def _despawn(self, idx: int) -> None:
        body = self._require(idx)
        self._unpark_all()
        self.space.remove(body, *body.shapes)
        self._touched = True
        self._bodies[idx] = None

    def _require(self, idx: int) -> pymunk.Body:
        body = self._bodies[idx] if 0 <= idx < len(self._bodies) else None
        if body is None:
            raise KeyError(f"no robot with index {idx}")
        return body

    def _free_copy(self) -> int:
        try:
            copy = self._copies.index(False)
            self._copies[copy] = True
            return copy
        except ValueError:
            return self._add_copy()

    def _add_copy(self) -> int:
        self._unpark_all()
        copy = len(self._copies)
        if copy >= self.columns * self.columns:
            raise RuntimeError(f"more than {self.columns**2} isolated arena copies")
        off = self._copy_offset(copy)
        new = []
        for x1, y1, x2, y2 in self.arena.walls:
            seg = pymunk.Segment(
                self.space.static_body, (off[0] + x1, off[1] + y1), (off[0] + x2, off[1] + y2), 0.0
            )
            seg.friction = 0.0
            seg.elasticity = 0.0
            new.append(seg)
        self._segments.extend(new)
        self._copies.append(True)
        if self._hash_cells < _hash_size(len(self._copies), self.mode):
            # grown geometrically, for twice the copies: each rebuild re-adds every wall, so
            # resizing for each new copy would make adding N copies cost N^2
            self._rebuild_hash(_hash_size(2 * len(self._copies), self.mode))
        else:
            self.space.add(*new)
        self._touched = True
        return copy

    def _rebuild_hash(self, cells: int) -> None:
        """Size pymunk's spatial hash to the copies, re-inserting the walls in canonical order.

        A hash cell is one arena copy (isolated) or four robot radii (shared). Bins list shapes
        in insertion order; re-adding every wall copy by copy keeps the order in which a robot
        meets its own walls, hence its contact order, the same however the space grew.
        """
        present = [s for s in self._segments if s.space is not None]
        if present:
            self.space.remove(*present)
        self._hash_cells = cells
        cell = self.pitch if self.mode == "isolated" else 4 * self.radius
        self.space.use_spatial_hash(cell, self._hash_cells)
        self.space.add(*self._segments)

    def _copy_offset(self, copy: int) -> np.ndarray:
        col, row = copy % self.columns, copy // self.columns
        return np.array([_BINADE + col * self.pitch, _BINADE + row * self.pitch]) + self._shift

    def _sync(self) -> None:
        """Rebuild the native order once after any number of adds, removals or placements
        (rebuilding after each would make adding N robots cost N^2)."""
        self.sync()

    def _reorder(self) -> None:
        """Map pymunk's native body order (dynamic bodies first) to robot indices."""
        by_id = {b.id: i for i, b in enumerate(self._bodies) if b is not None}
        buf = pb.Buffer()
        pb.get_space_bodies(self.space, pb.BodyFields.BODY_ID, buf)
        ids = np.frombuffer(buf.int_buf(), dtype=np.uintp)
        self._order = np.array([by_id[i] for i in ids if i in by_id], dtype=np.int64)
        self._active_mask = np.array([b is not None for b in self._bodies], dtype=bool)
        self._active = self._active_mask.view()
        self._active.flags.writeable = False
        self._identity = bool(np.array_equal(self._order, np.arange(len(self._bodies))))
        if not all(i in by_id for i in ids[: len(self._order)]):
            raise RuntimeError("pymunk no longer lists dynamic bodies before static ones")
        n_bodies = len(ids)  # static bodies come last and keep velocity zero
        self._vel = np.zeros(2 * n_bodies)
        self._vel_buf.set_float_buf(self._vel)
        self._get_buf = pb.Buffer()  # pymunk owns (and may grow) the memory it writes into
        self._set_call = _BatchCall(pb.BodyFields.VELOCITY, self._vel_buf, set_=True)
        self._get_call = _BatchCall(pb.BodyFields.POSITION, self._get_buf, set_=False)
        self._native = _native_table(self.space, self._set_call, self._get_call)
        if self._parked_now:
            raise RuntimeError("robots came or went with discs parked")
        self._parked = np.zeros(len(self._bodies), dtype=bool)
        self._streak = np.zeros(len(self._bodies), dtype=np.int64)
        self._shapes = np.array(
            [0 if b is None else _address(next(iter(b.shapes))._shape) for b in self._bodies],
            dtype=np.int64,
        )
        self._last = None

    def _get_positions(self) -> np.ndarray:
        self._last = self._get_call.view(self._advance(self._native, 0, False))
        return self._last.reshape(-1, 2)


def _hash_size(copies: int, mode: str) -> int:
    """Bins of the spatial hash: a prime >= 2 x copies (isolated) or 1031 (shared)."""
    want = 1031 if mode == "shared" else max(31, 2 * copies)
    want += want % 2 == 0
    while any(want % p == 0 for p in range(3, int(want**0.5) + 1, 2)):
        want += 2
    return want


class _BatchCall:
    """The cffi arguments of a `pymunk.batch` get or set of one field, built once.

    ``pymunk.batch.get_space_bodies`` and ``set_space_bodies`` build their cffi arguments on
    every call, which costs more than the copy itself for a few dozen robots. `_advance` runs
    the same native iterators from compiled code, with the addresses of `addresses`. A get
    writes into pymunk's own buffer (the iterator appends, growing it when needed); the numpy
    view of it (`view`) is rebuilt only when the buffer moves.
    """

    def __init__(self, fields: pb.BodyFields, buffer: pb.Buffer, *, set_: bool) -> None:
        self._array = buffer._float_arr
        self._data = pb.ffi.new("pmBatchedData *")
        self._data.fields = fields.value
        self._data.floatArray = self._array
        self._data.intArray = buffer._int_arr
        name = "pmSpaceBodySetIteratorFuncBatched" if set_ else "pmSpaceBodyGetIteratorFuncBatched"
        self._func = pb.ffi.addressof(pb.lib, name)
        self._num = self._array.num
        self._view = np.zeros(0)
        self._where = -1
        self._count = -1

    def addresses(self) -> tuple[int, int, int, int]:
        """The iterator, its data, its float array (``pmFloatArray *``), the array's count."""
        return (
            _address(self._func), _address(self._data), _address(self._array), self._num
        )  # fmt: skip

    @property
    def where(self) -> int:
        """The address of the last `view`'s values."""
        return self._where

    def view(self, where: int) -> np.ndarray:
        """A get's values, pymunk's buffer being at address `where` now."""
        array = self._array
        if where != self._where or self._count != array.num:  # pymunk's buffer moved
            size = pb.ffi.sizeof("cpFloat") * array.num
            self._view = np.frombuffer(pb.ffi.buffer(array.arr, size))
            self._where, self._count = where, array.num
        return self._view


def _address(cdata) -> int:
    return int(pb.ffi.cast("uintptr_t", cdata))


# `_advance`'s and `_park`'s table: what they call, with what, and where pymunk's get buffer's
# pointer is
(_STEP, _EACH, _SPACE, _SET_FUNC, _SET_DATA, _SET_NUM, _SET_COUNT, _GET_FUNC, _GET_DATA,
 _GET_NUM, _GET_ARR, _ADD_SHAPE, _REMOVE_SHAPE) = range(13)  # fmt: skip


def _native_table(space: pymunk.Space, set_call: _BatchCall, get_call: _BatchCall) -> np.ndarray:
    """The addresses `_advance` works with, valid while `space` and both calls live."""
    ffi, lib = pb.ffi, pb.lib
    set_func, set_data, set_array, set_count = set_call.addresses()
    get_func, get_data, get_array, _ = get_call.addresses()
    fields = dict(ffi.typeof("pmFloatArray").fields)
    if (ffi.sizeof(fields["num"].type), ffi.sizeof(fields["arr"].type)) != (4, 8):
        raise RuntimeError(  # `_advance` writes num as an int32 and reads arr as a pointer
            "pymunk's pmFloatArray is not {int num; ...; double *arr}: this pymunk is not one "
            "that world_server.physics supports (pyproject.toml pins the range)"
        )
    num, arr = ffi.offsetof("pmFloatArray", "num"), ffi.offsetof("pmFloatArray", "arr")
    return np.array(
        [
            _address(ffi.addressof(lib, "cpSpaceStep")),
            _address(ffi.addressof(lib, "cpSpaceEachBody")), _address(space._space), set_func,
            set_data, set_array + num, set_count, get_func, get_data, get_array + num,
            get_array + arr, _address(ffi.addressof(lib, "cpSpaceAddShape")),
            _address(ffi.addressof(lib, "cpSpaceRemoveShape")),
        ],
        dtype=np.int64,
    )  # fmt: skip


# swarm_protocol.native's intrinsics, which `kernel` puts here when `_advance` is compiled
call_p_f8 = call_pp = call_ppp = store_i32 = load_i64 = None


@kernel("i8(i8[::1], i8, b1)", intrinsics=("call_p_f8", "call_ppp", "store_i32", "load_i64"))
def _advance(table, steps, set_velocities):
    """`Physics.advance` in chipmunk's own functions (`table`: `_native_table`): the
    velocities set (with `set_velocities`), `steps` steps of dt = 1, the positions got; returns
    where pymunk's get buffer is now (it may move when it grows)."""
    each, space = table[_EACH], table[_SPACE]
    if set_velocities:
        store_i32(table[_SET_NUM], 0)  # the set iterator reads from the start of the array
        call_ppp(each, space, table[_SET_FUNC], table[_SET_DATA])
        store_i32(table[_SET_NUM], table[_SET_COUNT])
    for _ in range(steps):
        call_p_f8(table[_STEP], space, 1.0)
    store_i32(table[_GET_NUM], 0)  # the get iterator appends to the array
    call_ppp(each, space, table[_GET_FUNC], table[_GET_DATA])
    return load_i64(table[_GET_ARR])


# `_clearance_grid`'s grids by arena walls and cell: a run of 1024 isolated robots builds 32
# Worlds of the same maze (`experiments.runner`'s blocks), and a grid took 60 ms of each
_CLEARANCE_GRIDS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _clearance_grid(arena: Arena, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Per cell of side `cell` over the arena (and two cells around it), a lower bound of the
    distance from any point of the cell to the nearest wall: the distance from the cell's
    centre, less half its diagonal. Returns the grid (x cells, y cells) and its frame
    (x0, y0, 1 / cell): the cell of local point p is floor((p - (x0, y0)) / cell). The same
    arrays for the same walls, bounds and cell (no caller writes them)."""
    key = (arena.walls.shape, arena.walls.tobytes(), tuple(arena.bounds), float(cell))
    if key not in _CLEARANCE_GRIDS:
        if len(_CLEARANCE_GRIDS) >= 8:  # a process rarely holds more than two mazes
            _CLEARANCE_GRIDS.clear()
        _CLEARANCE_GRIDS[key] = _build_clearance_grid(arena, cell)
    return _CLEARANCE_GRIDS[key]


def _build_clearance_grid(arena: Arena, cell: float) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, x1, y1 = arena.bounds
    pad = 2 * cell
    nx, ny = math.ceil((x1 - x0 + 2 * pad) / cell), math.ceil((y1 - y0 + 2 * pad) / cell)
    cx = x0 - pad + (np.arange(nx) + 0.5) * cell
    cy = y0 - pad + (np.arange(ny) + 0.5) * cell
    centres = np.stack(np.meshgrid(cx, cy, indexing="ij"), axis=-1).reshape(-1, 2)
    nearest = wall_gaps(centres, arena.walls).min(axis=1).reshape(nx, ny)
    grid = nearest - cell * math.sqrt(0.5)
    return grid, np.array([x0 - pad, y0 - pad, 1.0 / cell])


@kernel(
    "i8(i8[::1], f8[::1], i8[::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], f8, i8, i8[::1],"
    " b1[::1], i8[::1])",
    intrinsics=("call_pp",),
)
def _park(table, native, order, offsets, velocity, clearance, frame, reach, needed, streak,
          parked, shapes):  # fmt: skip
    """Park the discs of robots that cannot touch a wall this control step and could not in
    the `needed` steps before; put back the others' (`table`: `_native_table`; `native`:
    pymunk's positions now, in its body order, as `velocity`). A robot cannot touch a wall if
    its cell's clearance exceeds `reach` (its radius) plus its speed. Returns how many robots
    are parked for this step."""
    space, count = table[_SPACE], 0
    nx, ny = clearance.shape
    for k in range(order.shape[0]):
        i = order[k]
        vx, vy = velocity[2 * k], velocity[2 * k + 1]
        fx = (native[2 * k] - offsets[i, 0] - frame[0]) * frame[2]
        fy = (native[2 * k + 1] - offsets[i, 1] - frame[1]) * frame[2]
        far = False
        if fx >= 0.0 and fy >= 0.0 and fx < nx and fy < ny:  # NaN is never inside
            far = clearance[int(fx), int(fy)] > reach + np.sqrt(vx * vx + vy * vy)
        if far and streak[i] >= needed:
            if not parked[i]:
                call_pp(table[_REMOVE_SHAPE], space, shapes[i])
                parked[i] = True
            count += 1
        elif parked[i]:
            call_pp(table[_ADD_SHAPE], space, shapes[i])
            parked[i] = False
        streak[i] = streak[i] + 1 if far else 0
    return count


# the compiled callees, which `kernel` puts here when `_step` is compiled
park_discs = native_steps = None


@kernel(
    "UniTuple(i8, 2)(i8[::1], f8[::1], i8[::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], f8, i8,"
    " i8[::1], b1[::1], i8[::1], b1, i8, i8)",
    calls={"park_discs": _park, "native_steps": _advance},
)
def _step(table, native, order, offsets, velocity, clearance, frame, reach, needed, streak,
          parked, shapes, park, where, steps):  # fmt: skip
    """One step of `Physics.advance` when nothing came or went (`Physics.step_args`): the
    discs parked (with `park`), the velocities set, `steps` steps, the positions got. Returns
    (how many robots are parked, where pymunk's positions are now: `native`'s address
    `where`, unless its buffer moved)."""
    count = 0
    if park:
        count = park_discs(
            table, native, order, offsets, velocity, clearance, frame, reach, needed, streak,
            parked, shapes,
        )  # fmt: skip
    return count, native_steps(table, steps, True)
