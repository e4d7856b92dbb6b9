"""Benchmarks: robot-steps per second of each layer, printed as a table or JSON lines.

``--world``: the World alone (physics + sensors) for N = 1, 64, 1024 robots in isolated mode
and 64 in shared mode, on one core. Robots are driven by commands that change every 50 steps
(like a controller crossing a corridor), so they drive, turn and bang into walls.

``--pipeline``: the in-process runner's whole loop (world, agents, visit traces, result
files), for N = 1, 64, 1024 runs of one fitness in one process, in steady state: the time
from a run's first evaluation end to its third (two evaluations of T steps, with their ends),
after a warm-up (so the start-up of a process, its imports and its kernels, is not in it:
``--startup`` times that on its own).

``--agent``: the agent core alone (controller, clustering, fitness, evaluation ends every
T = 2000 steps) for K = 1, 64, 1024 robots of one fitness. The sense stream is recorded
first from a World driven by robots of that fitness (up to 64 of them, tiled for more), so
the clusterer sees realistic sensori-motor vectors.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterator

import numpy as np

from robot_agent.agent import AgentBatch, AgentConfig, robot_seed
from swarm_protocol.messages import Sense
from world_server.world import World

FITNESS_NAMES = ("curiosity", "discovery", "displacement", "novelty")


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


def record_senses(fitness: str, k: int, steps: int, arena: str = "hard") -> list[Sense]:
    """`steps` senses for `k` robots of `fitness`, recorded from a World they drive."""
    kr = min(k, 64)
    cfg = AgentConfig(evaluations=10**6, steps=steps)
    agent = AgentBatch(
        list(range(kr)), [fitness] * kr, [robot_seed(1, r) for r in range(kr)], config=cfg
    )
    world = World(arena)
    world.add_robots(kr)
    readings, trans, rot, xy = world.sense(), np.zeros(kr), np.zeros(kr), world.xy.copy()
    frames = []
    for t in range(steps):
        frames.append((readings, trans, rot, xy))
        act, _ = agent.act(Sense(t, agent.robot_ids, readings, trans, rot, xy))
        res = world.step(act.commands)
        readings, trans, rot, xy = res.readings, res.translation_units, res.rotation_deg, res.xy
    reps = -(-k // kr)
    ids = tuple(range(k))
    return [
        Sense(t, ids, *(np.concatenate([a] * reps)[:k] for a in frame))
        for t, frame in enumerate(frames)
    ]


def bench_agent(fitness: str, k: int, *, steps: int, evaluation_steps: int = 2000) -> float:
    """Robot-steps/s of `AgentBatch.act` for `k` robots, evaluations of `evaluation_steps`."""
    senses = record_senses(fitness, k, evaluation_steps)
    agent = AgentBatch(
        list(range(k)),
        [fitness] * k,
        [robot_seed(0, r) for r in range(k)],
        config=AgentConfig(evaluations=10**6, steps=evaluation_steps),
    )
    start = time.perf_counter()
    for t in range(steps):
        agent.act(senses[t % evaluation_steps])
    return k * steps / (time.perf_counter() - start)


def agent_rows(quick: bool) -> Iterator[dict]:
    for fitness in FITNESS_NAMES:
        for k in (1, 64, 1024):
            steps = 2100 if not quick else 210
            rate = bench_agent(fitness, k, steps=steps, evaluation_steps=2000 if not quick else 200)
            yield {"bench": "agent", "fitness": fitness, "n": k, "robot_steps_per_s": round(rate)}


def _run_arena_s(
    fitness: str | list[str],
    n: int,
    steps: int,
    evaluations: int,
    *,
    record: bool = False,
    ends: dict[int, float] | None = None,
) -> float:
    """Seconds of one `run_arena` of `n` runs of each fitness. `ends`, if given, receives the
    time (perf_counter) at which the last run reported each evaluation done (1, 2, ...)."""
    import tempfile
    from pathlib import Path

    from experiments.config import ExperimentConfig
    from experiments.runner import Job, run_arena

    cfg = ExperimentConfig().replace("run", evaluations=evaluations, steps=steps)
    names = [fitness] if isinstance(fitness, str) else fitness
    jobs = [Job("hard", f, k) for f in names for k in range(n)]
    reported: dict[int, int] = {}

    def progress(job: Job, done: int, robot_steps: int) -> None:
        reported[done] = reported.get(done, 0) + 1
        if ends is not None and done and reported[done] == len(jobs):
            ends[done] = time.perf_counter()

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        run_arena(jobs, cfg, Path(tmp), record=record, progress=progress)
        return time.perf_counter() - start


def bench_pipeline(fitness: str, n: int, *, steps: int) -> float:
    """Robot-steps/s of `run_arena` for `n` runs of `fitness` in steady state: the time from
    the first evaluation end to the third of one run, two evaluations of `steps` ticks with
    their evaluation ends (fitness, the ES, the result files), best of two runs, after a
    warm-up run. The set-up of a run and its first evaluation (caches filling) are not in it,
    and one clock measures it: two timings of separate runs subtracted, as this bench did
    before, give nonsense when the machine's speed drifts between them."""
    _run_arena_s(fitness, n, min(steps, 100), 1)  # warm-up: imports, kernels, caches
    best = np.inf
    for _ in range(2):
        ends: dict[int, float] = {}
        _run_arena_s(fitness, n, steps, 3, ends=ends)
        best = min(best, ends[3] - ends[1])
    return n * steps * 2 / best


def pipeline_rows(quick: bool) -> Iterator[dict]:
    for fitness in FITNESS_NAMES:
        for n, steps in ((1, 2000), (64, 2000), (1024, 400)):
            steps = steps // 10 if quick else steps
            yield {
                "bench": "pipeline",
                "fitness": fitness,
                "n": n,
                "robot_steps_per_s": round(bench_pipeline(fitness, n, steps=steps)),
            }


_STARTUP = """
import time
t0 = time.perf_counter()
import numpy as np
from robot_agent.agent import AgentBatch, robot_seed
from world_server.loop import WorldLoop
from world_server.world import World
t1 = time.perf_counter()
agent = AgentBatch([0], ["curiosity"], [robot_seed(0, 0)])
loop = WorldLoop(World("hard"), steps=2000, protocol="paper", goal_radius_units=20.0)
slots = loop.add((0,))
t2 = time.perf_counter()
act, _ = agent.act(loop.sense(slots, (0,), tick=0))
loop.take_act(slots, act)
loop.step()
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def startup_rows(quick: bool) -> Iterator[dict]:
    """A fresh process's start-up, to its first tick: imports, then the kernels compiled (an
    empty numba cache) or loaded (a warm one), then the first tick; process start included."""
    import os
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for state in ("empty cache", "warm cache"):
            start = time.perf_counter()
            out = subprocess.run(
                [sys.executable, "-c", _STARTUP], env=env, capture_output=True, text=True,
                check=True, timeout=600,
            )  # fmt: skip
            total = time.perf_counter() - start
            imports, kernels, first = (float(x) for x in out.stdout.split())
            yield {
                "bench": "startup",
                "cache": state,
                "imports_s": round(imports, 2),
                "kernels_and_setup_s": round(kernels, 2),
                "first_tick_ms": round(first * 1e3, 2),
                "process_s": round(total, 2),
            }


def recording_rows(quick: bool) -> Iterator[dict]:
    """Size of the Rerun recording per 10,000 ticks for 32 robots, as the observer logs it:
    world snapshots every 10 ticks, poses decimated by ``pose_every`` (default 10), an
    evaluation end every 2000 ticks per robot (its series and a heat map refresh)."""
    import tempfile
    from pathlib import Path

    from observer.recorder import Recorder
    from world_server.arena import load_arena

    robots, ticks = 32, 1000 if quick else 10_000
    arena = load_arena("hard")
    rng = np.random.default_rng(0)
    for pose_every in (10, 50):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "r.rrd"
            rec = Recorder(path, arena, arena.grid(8), pose_every=pose_every)
            xy = rng.uniform(20, 180, (robots, 2))
            heading = rng.uniform(0, 2 * np.pi, robots)
            start = time.perf_counter()
            for t in range(0, ticks, 10):  # the world's snapshot period
                xy += rng.normal(0, 1.0, xy.shape)
                rec.log_poses(t, tuple(range(robots)), xy, heading, rng.uniform(0, 1, (robots, 8)))
                if t % 2000 == 0 and t:
                    for r in range(robots):
                        rec.log_evaluation(
                            robot_id=r,
                            evaluation=t // 2000,
                            tick=t,
                            fitness=1.0,
                            sigma=0.2,
                            sms_count=100,
                            restarts=0,
                        )
                        rec.add_visits(rng.integers(0, 600, 50))
                    rec.log_heatmap(t)
            rec.close()
            seconds = time.perf_counter() - start
            mb = path.stat().st_size / 1e6 * (10_000 / ticks)
        yield {
            "bench": "recording",
            "n": robots,
            "pose_every": pose_every,
            "mb_per_10k_ticks": round(mb, 2),
            "log_ms_per_10k_ticks": round(seconds * 1e3 * 10_000 / ticks),
        }


def _loop_s(n: int, steps: int, evaluations: int, record_every: int) -> tuple[float, list]:
    """Seconds of `evaluations` evaluations of `n` curiosity robots, world loop and agents in
    one process, the world keeping paths and the agents the sms of every `record_every`-th
    evaluation (0: neither); and the agents' sms traces."""
    from robot_agent.agent import AgentBatch, AgentConfig, robot_seed
    from world_server.loop import WorldLoop
    from world_server.world import World

    world = World("hard", mode="isolated")
    loop = WorldLoop(
        world, steps=steps, protocol="paper", goal_radius_units=20.0,
        record_paths=record_every > 0,
    )  # fmt: skip
    ids = tuple(range(n))
    slots = loop.add(ids)
    agent = AgentBatch(
        list(ids), ["curiosity"] * n, [robot_seed(0, r) for r in ids],
        config=AgentConfig(evaluations=evaluations, steps=steps), record_sms_every=record_every,
    )  # fmt: skip
    traces, ended = [], []
    start = time.perf_counter()
    sense = loop.sense(slots, ids, tick=0)
    while True:
        act, _ = agent.act(sense)
        traces += agent.sms_traces
        agent.sms_traces.clear()
        if act.done.all():
            return time.perf_counter() - start, traces + ended
        loop.take_act(slots, act)
        ended += [e.trace for e in loop.step() if e.trace.path_xy is not None][:1]
        sense = loop.sense(slots, ids, tick=loop.tick)


def sms_recording_rows(quick: bool) -> Iterator[dict]:
    """What recording the sensori-motor states costs a swarm: the bytes of an agent's
    `SmsTrace` and of the path a recorded trace carries (one evaluation of 2000 steps in the
    hard maze), and robot-steps/s of world and agents stepped in one process with nothing
    recorded, every 10th evaluation recorded (the default) and every evaluation (steady state:
    two evaluations less one, best of two, after a warm-up)."""
    from swarm_protocol import codec
    from swarm_protocol.messages import TraceMessage

    steps = 200 if quick else 2000
    _, found = _loop_s(1, steps, 1, 1)
    sms = next(t for t in found if hasattr(t, "clusters"))
    trace = next(t for t in found if hasattr(t, "fine_cells"))
    plain = TraceMessage(
        0, 0, 0, trace.fine_cells, trace.fine_steps, trace.end_xy, trace.end_heading_rad,
        trace.goal_distance_units, trace.goal_reached, trace.path_units,
    )  # fmt: skip
    with_path = TraceMessage(*[getattr(plain, f) for f in list(vars(plain))[:-2]], trace.path_xy)
    yield {
        "bench": "recording-sms-bytes",
        "steps": steps,
        "sms_states": len(sms.counts),
        "sms_trace_bytes": len(codec.encode(sms)),
        "trace_bytes": len(codec.encode(plain)),
        "trace_with_path_bytes": len(codec.encode(with_path)),
    }
    for n in (1, 64):
        settings = (0, 10, 1)
        for every in settings:
            _loop_s(n, min(steps, 100), 1, every)  # warm-up
        # the settings interleaved, best of three: the VM's speed drifts within minutes
        one = {e: min(_loop_s(n, steps, 1, e)[0] for _ in range(3)) for e in settings}
        two = {e: min(_loop_s(n, steps, 2, e)[0] for _ in range(3)) for e in settings}
        for every in settings:
            yield {
                "bench": "recording-sms",
                "n": n,
                "record_sms_every": every,
                "robot_steps_per_s": round(n * steps / max(two[every] - one[every], 1e-9)),
            }


def replicate_recording_rows(quick: bool) -> Iterator[dict]:
    """What ``replicate --record`` costs an in-process batch: the wall time of 4 runs of each
    fitness (16 robots stepped together, as a replicate worker steps its runs), 50 evaluations
    of 2000 steps, without and with the recordings (set-up and closing included: a short run
    pays them, and most new bests come early, so the share falls as runs grow)."""
    steps, evaluations = (200, 5) if quick else (2000, 50)
    fitnesses = list(FITNESS_NAMES)
    _run_arena_s(fitnesses, 1, 100, 1, record=True)  # warm-up: imports, kernels, rerun
    plain = min(_run_arena_s(fitnesses, 4, steps, evaluations) for _ in range(2))
    recorded = min(_run_arena_s(fitnesses, 4, steps, evaluations, record=True) for _ in range(2))
    yield {
        "bench": "recording-replicate",
        "runs": 4 * len(fitnesses),
        "evaluations": evaluations,
        "steps": steps,
        "plain_s": round(plain, 2),
        "recorded_s": round(recorded, 2),
        "overhead_percent": round(100 * (recorded - plain) / plain, 1),
    }


def all_recording_rows(quick: bool) -> Iterator[dict]:
    yield from recording_rows(quick)
    yield from sms_recording_rows(quick)
    yield from replicate_recording_rows(quick)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="measure robot-steps/s",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--world", action="store_true", help="the World alone")
    p.add_argument("--agent", action="store_true", help="the agent core alone")
    p.add_argument("--pipeline", action="store_true", help="world + agents, in-process")
    p.add_argument(
        "--swarm",
        action="store_true",
        help="over Zenoh: lockstep swarms beside the bare Zenoh ceiling",
    )
    p.add_argument(
        "--recording",
        action="store_true",
        help="the Rerun recording: file size for 32 robots, what recording sms costs a swarm "
        "(bytes, robot-steps/s), what replicate --record costs",
    )
    p.add_argument(
        "--startup",
        action="store_true",
        help="a fresh process to its first tick, with an empty and a warm kernel cache",
    )
    p.add_argument(
        "--soak",
        action="store_true",
        help="128 agent processes in lockstep for 10 minutes (not in the default set)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--quick", action="store_true", help="10x fewer steps (a smoke test)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from benchmarks.swarm import soak_rows, swarm_rows  # the shell module: zenoh

    benches = {
        "world": world_rows,
        "agent": agent_rows,
        "pipeline": pipeline_rows,
        "swarm": swarm_rows,
        "soak": soak_rows,
        "recording": all_recording_rows,
        "startup": startup_rows,
    }
    default = [name for name in benches if name != "soak"]
    selected = [name for name in benches if getattr(args, name)] or default
    rows = []
    for name in selected:
        for row in benches[name](args.quick):
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
    if not args.json:
        print(format_table(rows))
    return 0


def format_table(rows: list[dict]) -> str:
    """A plain-text table; robot-steps/s (when rows have it) last, right-aligned."""
    rate = "robot_steps_per_s"
    keys = list(dict.fromkeys(k for r in rows for k in r if k != rate))
    if any(rate in r for r in rows):
        keys.append(rate)

    def cell(r: dict, k: str) -> str:
        v = r.get(k, "")
        return f"{v:,}" if k == rate and v != "" else str(v)

    cells = [[cell(r, k) for k in keys] for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    line = "  ".join(k.ljust(w) for k, w in zip(keys, widths, strict=True))
    last = len(keys) - 1 if keys[-1] == rate else -1
    body = [
        "  ".join(
            c.rjust(w) if i == last else c.ljust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in cells
    ]
    return "\n".join([line, "-" * len(line), *body])
