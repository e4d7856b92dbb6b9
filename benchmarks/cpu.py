"""Where a lockstep swarm's CPU goes, and what a World's step costs beside other work.

``python -m benchmarks.cpu swarm A K``: `benchmarks.swarm`'s processes (A agents of K robots,
or with ``--null`` the null world and agents of the Zenoh ceiling), warmed up, then over a
window of ``--seconds`` the ticks/s and each process's CPU a tick, thread by thread, from
/proc/PID/task/TID/stat, and how long each main thread waited, runnable, for a CPU
(schedstat). ``--attach 'CMD {world}'`` runs a profiler on the world's pid (or
``{agent}``, the first agent's) during the window, ``--pin 0:1`` puts the world's threads on
CPU 0 and the agents' on CPU 1 before it.

``python -m benchmarks.cpu step``: one 64-robot isolated World's step in process, alone, with
a second World stepped in turn, and with ``--junk-mb`` MB written between two steps (what the
rest of a swarm's tick does to the caches), the three kinds alternated in blocks; medians.
Run it under ``taskset -c 1``.

``python -m benchmarks.cpu shell A K``: the world server's work for A agents of K robots in
process, without zenoh: each agent's act read from its payload (by its `Hosted` reader, as
the node reads it), handed to the `Clock`, its commands carried out on the `Shards` (take,
step, the next senses written as the node's `Shards` write them); then the same shards'
steps alone. What a tick of the world's main thread costs beside its puts and its
wake-ups. Run it under ``taskset -c 1``.

Linux only (/proc). Figures in `docs/results/benchmarks.md`.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.swarm import _free_endpoint, _measure, _rss_mb, _start
from operations.processes import stop_all

_HZ = os.sysconf("SC_CLK_TCK")


def thread_cpu(pid: int) -> dict[tuple[int, str], float]:
    """CPU seconds (user + system) of each thread of `pid`, by (tid, name)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:  # the thread ended
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat.rsplit(")", 1)[1].split()
        out[(int(tid), name)] = (int(fields[11]) + int(fields[12])) / _HZ
    return out


def run_queue_wait(pid: int) -> float:
    """Seconds the main thread of `pid` has waited, runnable, for a CPU (the kernel's
    /proc/PID/task/PID/schedstat: time on a CPU, time waiting on a run queue, timeslices)."""
    return int(Path(f"/proc/{pid}/task/{pid}/schedstat").read_text().split()[1]) / 1e9


def per_tick(before: dict, after: dict, ticks: float, main_tid: int) -> dict[str, float]:
    """Microseconds of CPU a tick by thread: the main thread as ``main``, the others by name
    (zenoh's runtime threads ``rx-0``, ``acc-1``, ...; Python's own are named ``python``),
    threads of one name summed. Threads that used none are left out; one that ended in the
    window is missed (/proc no longer lists it)."""
    out: dict[str, float] = {}
    for key, cpu in after.items():
        spent = cpu - before.get(key, 0.0)  # a thread born in the window: all of its CPU
        if spent > 0:
            name = "main" if key[0] == main_tid else key[1]
            out[name] = out.get(name, 0.0) + 1e6 * spent / ticks
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _pin(pid: int, cpus: set[int]) -> None:
    for tid in os.listdir(f"/proc/{pid}/task"):
        os.sched_setaffinity(int(tid), cpus)


def swarm_cpu(
    agents: int, per_agent: int, *, null: bool, seconds: float, attach: str | None = None,
    pin: str | None = None,
) -> dict:  # fmt: skip
    """One window's ticks/s and every process's CPU a tick, thread by thread."""
    endpoint = _free_endpoint()
    robots = agents * per_agent
    with tempfile.TemporaryDirectory() as tmp:
        procs = _start(Path(tmp), endpoint, agents, per_agent, null=null)
        try:
            _measure(endpoint, robots, 2.0, 60 + 0.5 * agents, procs=procs, per_agent=per_agent)
            world = procs[0].proc.pid
            # null agents follow the world; real ones too, and the spawner comes last
            agent_pids = [c.proc.pid for c in (procs[1:] if null else procs[1:-1])]
            if pin:
                world_cpus, agent_cpus = (
                    {int(c) for c in part.split(",")} for part in pin.split(":")
                )
                _pin(world, world_cpus)
                for pid in agent_pids:
                    _pin(pid, agent_cpus)
                _measure(endpoint, robots, 2.0, startup_s=60)
            profiler = None
            if attach:
                cmd = shlex.split(attach.format(world=world, agent=agent_pids[0]))
                profiler = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
                time.sleep(1.0)  # attached before the window opens
            pids = [world, *agent_pids]
            before = {pid: thread_cpu(pid) for pid in pids}
            waited = {pid: run_queue_wait(pid) for pid in pids}
            rate = _measure(endpoint, robots, seconds, startup_s=60)
            after = {pid: thread_cpu(pid) for pid in pids}
            waited = {pid: run_queue_wait(pid) - w for pid, w in waited.items()}
            if profiler is not None:
                profiler.wait(timeout=max(60.0, 2 * seconds))
        finally:
            stop_all(procs[::-1], grace_s=15)
    ticks = rate * seconds
    world_threads = per_tick(before[world], after[world], ticks, world)
    agent_threads = [per_tick(before[p], after[p], ticks, p) for p in agent_pids]
    return {
        "agents": agents, "robots_per_agent": per_agent, "null": null, "pids": pids,
        "ticks_per_s": rate, "robot_steps_per_s": rate * robots,
        "world_us": sum(world_threads.values()), "world_threads_us": world_threads,
        "agents_us": [sum(a.values()) for a in agent_threads],
        "agent0_threads_us": agent_threads[0],
        # the main threads' wait for a CPU while runnable, a tick
        "world_main_wait_us": 1e6 * waited[world] / ticks,
        "agents_main_wait_us": [1e6 * waited[p] / ticks for p in agent_pids],
    }  # fmt: skip


def step_costs(
    junk_mb: int = 8, blocks: int = 6, steps: int = 600, *, commands: str = "bench", seed: int = 0
) -> dict:
    """Microseconds of a 64-robot isolated step (the hard maze), alone, beside a second World
    stepped in turn, and with `junk_mb` MB written before each step, the kinds alternated
    block by block. A new draw of commands every 50 steps: `bench --world`'s (``bench``:
    speed in [-1, 1], turn in [-20, 20]) or both in [-1, 1] (``uniform``). Medians over
    `blocks`, and each block's figure; and what a World adds to the process's resident memory
    (``world_mb``, four more made) and its pymunk shapes."""
    from world_server.world import World

    def world() -> World:
        w = World("hard", mode="isolated")
        w.add_robots(64)
        w.step(np.zeros((64, 2)))
        return w

    worlds = [world(), world()]  # the kernels loaded, the maze's grids built
    resident = _rss_mb(os.getpid())
    more = [world() for _ in range(4)]
    world_mb = (_rss_mb(os.getpid()) - resident) / len(more)
    shapes = len(more[0].physics.space.shapes)
    del more
    rng = np.random.default_rng(seed)
    if commands not in ("bench", "uniform"):
        raise ValueError(f"commands are 'bench' or 'uniform', not {commands!r}")
    turn = 20.0 if commands == "bench" else 1.0
    draws = [
        np.column_stack([rng.uniform(-1, 1, 64), rng.uniform(-turn, turn, 64)]) for _ in range(64)
    ]
    junk = np.zeros(junk_mb << 20, np.uint8)
    between = f"{junk_mb}_mb_between"
    kinds = {
        "alone": (worlds[:1], False),
        "two_worlds": (worlds, False),
        between: (worlds[:1], True),
    }
    seen: dict[str, list[float]] = {kind: [] for kind in kinds}
    t = 0
    for _ in range(blocks):
        for kind, (stepped, thrash) in kinds.items():
            spent, n = 0.0, 0
            for _ in range(steps):
                cmd = draws[(t // 50) % len(draws)]
                t += 1
                for w in stepped:
                    if thrash:
                        junk += 1
                    start = time.perf_counter()
                    w.step(cmd)
                    spent += time.perf_counter() - start
                    n += 1
            seen[kind].append(1e6 * spent / n)
    out = {"world_mb": world_mb, "shapes": shapes}
    return out | {
        kind: {"median_us": float(np.median(v)), "blocks_us": v} for kind, v in seen.items()
    }


def shell_costs(agents: int, per_agent: int, ticks: int = 3000, *, warmup: int = 300) -> dict:
    """Microseconds a tick of the world's shell for `agents` agents of `per_agent` robots in
    the hard maze (isolated, lockstep, `OWN_SHARD_ROBOTS`), without zenoh: every agent's act
    read, handed to the clock and carried out, its senses written (``shell_us``, the steps
    included); then the same shards' steps alone (``steps_us``), and what the rest costs an
    agent (``per_agent_us``). Acts come from an `ActWriter` (not timed), with commands in
    [-1, 1] drawn anew every 50 ticks; ``senses`` counts the payloads written."""
    from swarm_protocol import tickwire
    from swarm_protocol.config import RunConfig
    from swarm_protocol.messages import Act
    from swarm_protocol.tickwire import ActWriter
    from world_server.clock import ActIn, Clock, Joined
    from world_server.node import OWN_SHARD_ROBOTS
    from world_server.shards import Shards
    from world_server.world import World

    tickwire.load()
    run = RunConfig()
    names = [f"agent-{a}" for a in range(agents)]
    ids = {n: tuple(range(a * per_agent, (a + 1) * per_agent)) for a, n in enumerate(names)}
    acts = {n: ActWriter(ids[n]) for n in names}
    count = [0]

    def on_payload(agent_id: str, payload) -> None:  # the node puts it
        count[0] += 1

    shards = Shards(
        World("hard", mode="isolated"), run, goal_radius_units=20.0, hold_commands=False,
        send_position=False, on_payload=on_payload, on_ended=lambda ended: None,
    )  # fmt: skip
    clock = Clock(own_shard_robots=OWN_SHARD_ROBOTS)
    for n in names:
        shards.carry_out(clock.handle(Joined(n, ids[n]), 0.0))
    rng = np.random.default_rng(0)
    draws = rng.uniform(-1.0, 1.0, (64, per_agent, 2))
    done = np.zeros(per_agent, bool)
    spent = 0.0
    for t in range(warmup + ticks):
        cmd = draws[(t // 50) % len(draws)]
        step = np.full(per_agent, t % run.steps, np.int64)
        evaluation = np.full(per_agent, t // run.steps, np.int64)
        for n in names:
            act = Act(clock.members[n].sent_tick, ids[n], cmd, evaluation, step, done)
            payload = bytes(acts[n].write(act))
            start = time.perf_counter()
            read = shards.hosted[n].reader.read(payload)  # as the node reads it
            shards.carry_out(clock.handle(ActIn(n, read), time.monotonic()))
            if t >= warmup:
                spent += time.perf_counter() - start
    senses = count[0]
    loops = list(shards.loops.values())
    start = time.perf_counter()
    for t in range(ticks):
        for loop in loops:
            loop.commands[:] = draws[(t // 50) % len(draws)]  # one row per robot, or every robot
            loop.step()
    steps_s = time.perf_counter() - start
    shell_us, steps_us = 1e6 * spent / ticks, 1e6 * steps_s / ticks
    return {
        "agents": agents, "robots_per_agent": per_agent, "ticks": ticks, "senses": senses,
        "shards": len(loops), "shell_us": shell_us, "steps_us": steps_us,
        "per_agent_us": (shell_us - steps_us) / agents,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.cpu", description=__doc__.split("\n\n")[0]
    )
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("swarm", help="each process's CPU a tick, thread by thread")
    s.add_argument("agents", type=int)
    s.add_argument("robots_per_agent", type=int)
    s.add_argument("--null", action="store_true", help="the Zenoh ceiling's null processes")
    s.add_argument("--seconds", type=float, default=8.0)
    s.add_argument("--attach", help="a command run during the window: {world}, {agent} are pids")
    s.add_argument("--pin", help="WORLD_CPUS:AGENT_CPUS, e.g. 0:1")
    st = sub.add_parser("step", help="a 64-robot World's step, alone and after other work")
    st.add_argument("--junk-mb", type=int, default=8)
    st.add_argument("--blocks", type=int, default=6)
    st.add_argument("--commands", choices=("bench", "uniform"), default="bench")
    sh = sub.add_parser("shell", help="the world's per-act work in process, without zenoh")
    sh.add_argument("agents", type=int)
    sh.add_argument("robots_per_agent", type=int)
    sh.add_argument("--ticks", type=int, default=3000)
    args = p.parse_args(argv)
    if args.what == "shell":
        r = shell_costs(args.agents, args.robots_per_agent, args.ticks)
        print(
            f"{r['agents']} x {r['robots_per_agent']} in {r['shards']} shard(s): "
            f"{r['shell_us']:.1f} us a tick, the steps alone {r['steps_us']:.1f}, "
            f"the rest {r['per_agent_us']:.1f} us an agent"
        )
        return 0
    if args.what == "step":
        costs = step_costs(args.junk_mb, args.blocks, commands=args.commands)
        world_mb, shapes = costs.pop("world_mb"), costs.pop("shapes")
        print(f"a 64-robot World: {shapes} pymunk shapes, {world_mb:.2f} MiB resident")
        for kind, figures in costs.items():
            blocks = " ".join(f"{v:.1f}" for v in figures["blocks_us"])
            print(f"{kind:>16}: median {figures['median_us']:.1f} us a step ({blocks})")
        return 0
    r = swarm_cpu(
        args.agents, args.robots_per_agent, null=args.null, seconds=args.seconds,
        attach=args.attach, pin=args.pin,
    )  # fmt: skip
    threads = ", ".join(f"{k} {v:.0f}" for k, v in r["world_threads_us"].items())
    print(f"{r['ticks_per_s']:,.0f} ticks/s, {r['robot_steps_per_s']:,.0f} robot-steps/s")
    print(f"world: {r['world_us']:.0f} us of CPU a tick ({threads})")
    waits = " ".join(f"{v:.0f}" for v in r["agents_main_wait_us"])
    print(
        f"waiting for a CPU, a tick: the world's main thread {r['world_main_wait_us']:.0f} us,"
        f" the agents' {waits} us"
    )
    print("agents: " + " ".join(f"{v:.0f}" for v in r["agents_us"]) + " us of CPU a tick")
    print("agent 0: " + ", ".join(f"{k} {v:.0f}" for k, v in r["agent0_threads_us"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
