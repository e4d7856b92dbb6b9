"""``python -m experiments compile``: fill numba's disk cache with every per-tick kernel.

Each process that steps robots loads its kernels from numba's on-disk cache when its first
batch is made (`swarm_protocol.compiled`); on a fresh install the cache is empty and every
such process compiles them itself (about 10 s each on this project's 2-core reference
machine). The launcher runs this once, beside the world's start, before it starts N agents,
so that N processes do not all compile the same code at once on a cold cache; it is also
how a user warms a new install by hand.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time

from robot_agent.spawner import KERNEL_MODULES as AGENT_KERNEL_MODULES
from swarm_protocol.compiled import registered

# every module that defines a kernel: the world's and the agent's (which the spawner loads);
# a test checks that this list misses none
KERNEL_MODULES = (
    "world_server.physics",
    "world_server.world",
    "world_server.sensors",
    "world_server.trace",
    "world_server.loop",
    *AGENT_KERNEL_MODULES,
    "experiments.fused",
)


def compile_all() -> dict[str, float]:
    """Load (or compile and cache) every kernel: its qualified name -> seconds it took."""
    for name in KERNEL_MODULES:
        importlib.import_module(name)
    took = {}
    for factory in registered():
        t0 = time.perf_counter()
        factory()
        took[f"{factory.python.__module__}.{factory.python.__qualname__}"] = (
            time.perf_counter() - t0
        )
    return took


def add_parser(sub) -> None:
    p = sub.add_parser("compile", help="fill numba's disk cache with every per-tick kernel")
    p.add_argument("--verbose", action="store_true", help="print each kernel's time")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    took = compile_all()
    if args.verbose:
        for name, s in took.items():
            print(f"{s:8.3f} s  {name}", file=sys.stderr)
    print(f"{len(took)} kernels ready in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0
