"""A measurement for a design question of issue 14, not part of the model: isolated robots'
contacts solved by one compiled loop instead of pymunk.

DESIGN.md section 7 keeps pymunk as the contact solver. In isolated mode pymunk's step is
about 42% of a pipeline robot-step's instructions, and at N = 1024 its broad phase misses the
L2 cache on every wall it meets (`docs/results/benchmarks.md`, 2026-12-18, late morning).
This module measures what the other choice would give. `_resolve` does what pymunk does with
the project's settings (`world_server.physics`: damping 0, collision bias 0, no friction, no
restitution, infinite moment of inertia, segments of radius 0):

- each of the 1 + ``settle_steps`` steps moves a robot by its velocity (the command, in the
  first step only) plus the correction left by the step before, then finds the walls the
  disc overlaps;
- the correction is ``solver_iterations`` passes of sequential bias impulses over those
  contacts, each contact pushing out by its overlap beyond the slop, accumulated impulses
  clamped at zero;
- the walls are taken in the order pymunk's hash bin lists a copy's walls: the wall added
  last first. In a two-wall corner the order of the two impulses changes the result.

Its positions stay within pymunk's own resolution of pymunk's (2**-32 units, `fidelity`),
not bit for bit: it computes in local coordinates, in its own order. `patched` swaps it in
for `Physics.advance` in isolated mode, for this process, to time the pipeline with it.

``python -m benchmarks.contacts`` prints its cost beside pymunk's, its fidelity, and the
pipeline's steady-state rate with each.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Iterator

import numpy as np

from swarm_protocol.compiled import kernel
from world_server import physics as _physics
from world_server.world import World

__all__ = ["cost", "fidelity", "patched"]


@kernel("void(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8, f8, i8, i8, f8[:, ::1], f8[::1],"
        " f8[::1])")  # fmt: skip
def _resolve(xy, velocity, bias, walls, radius, slop, steps, iterations, normal, gap, impulse):
    """Move every robot one control step; `bias` (N, 2) carries each robot's last correction
    from one call to the next. `normal`, `gap`, `impulse`: scratch for one robot's contacts
    (as many rows as walls)."""
    for r in range(xy.shape[0]):
        x = xy[r, 0] + velocity[r, 0] + bias[r, 0]
        y = xy[r, 1] + velocity[r, 1] + bias[r, 1]
        for step in range(steps):
            if step > 0:
                x += bias[r, 0]
                y += bias[r, 1]
            k = 0
            for w in range(walls.shape[0] - 1, -1, -1):
                ax, ay, bx, by = walls[w, 0], walls[w, 1], walls[w, 2], walls[w, 3]
                if (x + radius < min(ax, bx) or x - radius > max(ax, bx)
                        or y + radius < min(ay, by) or y - radius > max(ay, by)):  # fmt: skip
                    continue
                ex, ey = bx - ax, by - ay
                t = min(1.0, max(0.0, ((x - ax) * ex + (y - ay) * ey) / (ex * ex + ey * ey)))
                dx, dy = x - (ax + t * ex), y - (ay + t * ey)
                d2 = dx * dx + dy * dy
                if d2 < radius * radius:
                    d = np.sqrt(d2)
                    if d > 0.0:
                        normal[k, 0], normal[k, 1] = dx / d, dy / d
                    else:
                        normal[k, 0], normal[k, 1] = 0.0, 1.0
                    gap[k] = d - radius  # negative: the overlap
                    impulse[k] = 0.0
                    k += 1
            vx, vy = 0.0, 0.0
            for _ in range(iterations):
                for c in range(k):
                    target = -min(0.0, gap[c] + slop)
                    old = impulse[c]
                    impulse[c] = max(old + target - (vx * normal[c, 0] + vy * normal[c, 1]), 0.0)
                    vx += normal[c, 0] * (impulse[c] - old)
                    vy += normal[c, 1] * (impulse[c] - old)
            bias[r, 0], bias[r, 1] = vx, vy
        xy[r, 0], xy[r, 1] = x, y


class _Contacts:
    """One Physics' robots for `_resolve`: local positions and corrections by robot index."""

    def __init__(self, phys: _physics.Physics) -> None:
        phys.sync()
        self.xy = np.ascontiguousarray(phys.positions(), dtype=float)
        self.bias = np.zeros_like(self.xy)
        # `patched`'s buffers: velocities by robot, positions by robot then in pymunk's order
        self.velocity, self.shifted, self.native = (np.empty_like(self.xy) for _ in range(3))
        self.walls = np.ascontiguousarray(phys.arena.walls, dtype=float).reshape(-1, 4)
        w = max(1, len(self.walls))
        self.normal, self.gap, self.impulse = np.zeros((w, 2)), np.zeros(w), np.zeros(w)
        self.kernel = _resolve()

    def step(self, phys: _physics.Physics, velocity: np.ndarray) -> None:
        cfg = phys.config
        self.kernel(
            self.xy, velocity, self.bias, self.walls, phys.radius, cfg.collision_slop_units,
            1 + cfg.settle_steps_isolated, cfg.solver_iterations, self.normal, self.gap,
            self.impulse,
        )  # fmt: skip


@contextlib.contextmanager
def patched() -> Iterator[None]:
    """`Physics.advance` of isolated worlds made in this process by `_resolve` instead of
    pymunk (`place` keeps both in step), until the block ends."""
    cls = _physics.Physics
    advance, place, ready = cls.advance, cls.place, cls.ready

    def _state(self) -> _Contacts:
        got = self.__dict__.get("_contacts")
        if got is None:  # from pymunk's positions, which stop moving from here on
            got = self.__dict__["_contacts"] = _Contacts(self)
        elif len(got.xy) != len(self.order_array):
            raise RuntimeError("benchmarks.contacts.patched: robots came or went after a step")
        return got

    def new_place(self, indices, xy) -> None:
        place(self, indices, xy)
        if self.mode == "isolated":
            got = _state(self)
            for i, p in zip(indices, np.asarray(xy, dtype=float).reshape(-1, 2), strict=True):
                got.xy[int(i)], got.bias[int(i)] = p, 0.0

    def new_advance(self) -> np.ndarray:
        if self.mode != "isolated":
            return advance(self)
        self.sync()
        got = _state(self)
        n, order = len(self.order_array), self.order_array  # pymunk's body k is robot order[k]
        got.velocity[order] = self.velocity_array.reshape(-1, 2)[:n]
        got.step(self, got.velocity)
        np.add(got.xy, self.offsets[:n], out=got.shifted)
        return np.take(got.shifted, order, axis=0, out=got.native).ravel()

    # never `ready`: a world's step and the runner's stretches (which call pymunk from their
    # kernels) take the path through `advance`
    never = property(lambda self: False if self.mode == "isolated" else ready.fget(self))
    cls.advance, cls.place, cls.ready = new_advance, new_place, never
    try:
        yield
    finally:
        cls.advance, cls.place, cls.ready = advance, place, ready


def _motion(rng: np.random.Generator, n: int, steps: int, speed: float) -> np.ndarray:
    """Velocities (steps, n, 2) at full speed along headings that wander, so robots run
    along walls, into corners and away."""
    heading = np.cumsum(rng.uniform(-0.3, 0.3, (steps, n)), axis=0)
    return np.stack([np.cos(heading), np.sin(heading)], -1) * speed


def _setup(
    n: int, steps: int, arena: str, seed: int
) -> tuple[_physics.Physics, _Contacts, np.ndarray]:
    """`n` isolated robots at the start: their Physics, `_resolve`'s state for them, and a
    motion (C-contiguous rows) to drive both with."""
    world = World(arena, mode="isolated")
    for _ in range(n):
        world.add_robot()
    phys = world.physics
    motion = _motion(np.random.default_rng(seed), n, steps, world.robot.max_translation_units)
    return phys, _Contacts(phys), motion


def fidelity(n: int = 16, steps: int = 3000, *, arena: str = "hard", seed: int = 1) -> dict:
    """The largest difference (units) between pymunk's positions and `_resolve`'s after one
    control step from the same positions, over `steps` steps of `n` robots; and how many of
    those robot-steps met a wall."""
    phys, state, motion = _setup(n, steps, arena, seed)
    vel = phys.velocity_array.reshape(-1, 2)[:n]
    worst, touched = 0.0, 0
    for v in motion:
        start = state.xy.copy()
        state.step(phys, v)
        np.take(v, phys.order_array, axis=0, out=vel)
        phys.advance()
        theirs = phys.positions()
        worst = max(worst, float(np.abs(theirs - state.xy).max()))
        touched += int(np.count_nonzero(np.abs(state.xy - start - v).max(axis=1) > 1e-12))
        state.xy[:] = theirs  # each step from pymunk's positions: no drift to compare
    return {"robots": n, "steps": steps, "worst_units": worst, "robot_steps_touching": touched}


def cost(n: int, steps: int, *, arena: str = "hard", seed: int = 1) -> dict:
    """us a robot-step of `_resolve` and of pymunk's `advance`, on the same motion."""
    phys, state, motion = _setup(n, steps, arena, seed)
    state.step(phys, motion[0])  # loaded before timing
    start = time.perf_counter()
    for v in motion:
        state.step(phys, v)
    ours = time.perf_counter() - start
    vel = phys.velocity_array.reshape(-1, 2)[:n]
    start = time.perf_counter()
    for v in motion:
        np.take(v, phys.order_array, axis=0, out=vel)
        phys.advance()
    theirs = time.perf_counter() - start
    per = 1e6 / (n * steps)
    return {"robots": n, "compiled_us": round(ours * per, 3), "pymunk_us": round(theirs * per, 3)}


def main(argv: list[str] | None = None) -> int:
    from benchmarks.bench import bench_pipeline

    parser = argparse.ArgumentParser(prog="python -m benchmarks.contacts", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="shorter runs (a smoke test)")
    args = parser.parse_args(argv)
    scale = 10 if args.quick else 1
    print("fidelity:", fidelity(16, 3000 // scale))
    for n in (1, 64, 1024):
        print("cost:", cost(n, max(50, 64_000 // n // scale)))
    for n, steps in ((64, 2000), (1024, 400)):
        steps //= scale
        with_pymunk = bench_pipeline("curiosity", n, steps=steps)
        with patched():
            compiled = bench_pipeline("curiosity", n, steps=steps)
        print(f"pipeline, curiosity, N = {n}: {with_pymunk:,.0f} robot-steps/s with pymunk, "
              f"{compiled:,.0f} with the compiled contacts")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
