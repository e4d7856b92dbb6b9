"""Benchmarks: robot-steps per second of each layer, printed as a table or JSON lines.

``--world``: the World alone (physics + sensors) for N = 1, 64, 1024 robots in isolated mode
and 64 in shared mode, on one core. Robots are driven by commands that change every 50 steps
(like a controller crossing a corridor), so they drive, turn and bang into walls.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterator

import numpy as np

from world_server.world import World


def bench_world(n: int, mode: str, *, steps: int, arena: str = "hard") -> float:
    """Robot-steps/s of `World.step` for `n` robots (after a short warm-up)."""
    world = World(arena, mode=mode)
    world.add_robots(n)
    rng = np.random.default_rng(0)
    cmd = np.zeros((n, 2))
    for _ in range(20):
        world.step(cmd)
    start = time.perf_counter()
    for t in range(steps):
        if t % 50 == 0:
            cmd[:, 0] = rng.uniform(-1, 1, n)
            cmd[:, 1] = rng.uniform(-20, 20, n)
        world.step(cmd)
    return n * steps / (time.perf_counter() - start)


def world_rows(quick: bool) -> Iterator[dict]:
    scale = 0.1 if quick else 1.0
    for mode, n, steps in (
        ("isolated", 1, 4000),
        ("isolated", 64, 2000),
        ("isolated", 1024, 300),
        ("shared", 64, 1000),
    ):
        rate = bench_world(n, mode, steps=max(20, int(steps * scale)))
        yield {"bench": "world", "mode": mode, "n": n, "robot_steps_per_s": round(rate)}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="measure robot-steps/s",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--world", action="store_true", help="the World alone")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--quick", action="store_true", help="10x fewer steps (a smoke test)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    selected = [name for name in ("world",) if getattr(args, name)] or ["world"]
    rows = []
    for name in selected:
        for row in {"world": world_rows}[name](args.quick):
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
    if not args.json:
        print(format_table(rows))
    return 0


def format_table(rows: list[dict]) -> str:
    keys = [k for k in rows[0] if k != "robot_steps_per_s"] + ["robot_steps_per_s"]
    cells = [
        [str(r.get(k, "")) if k != "robot_steps_per_s" else f"{r[k]:,}" for k in keys] for r in rows
    ]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    line = "  ".join(k.ljust(w) for k, w in zip(keys, widths, strict=True))
    body = [
        "  ".join(
            c.rjust(w) if i == len(keys) - 1 else c.ljust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in cells
    ]
    return "\n".join([line, "-" * len(line), *body])
