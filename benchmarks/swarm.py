"""The networked benchmarks: lockstep robot-steps/s over Zenoh, beside the bare ceiling.

``swarm``: a world server and A agent processes of K robots each (curiosity, isolated arena,
lockstep), measured from the world's status messages once every robot has joined.
``zenoh-ceiling``: the same processes and messages (a batched Sense of K robots out, an Act
back, per agent per tick) with nothing computed: a null world and null agents from this
module, started as their own processes. The ratio says what the robots' own work costs.
"""

from __future__ import annotations

import argparse
import contextlib
import queue
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from operations.processes import Child, agent_spawner, free_port, stop_all, wait_ready
from swarm_protocol import codec
from swarm_protocol import node as znode
from swarm_protocol.keys import Keys
from swarm_protocol.messages import Act, Sense, WorldStatus

RUN_ID = "bench"


def _free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def _spawn(args: list[str], log: Path) -> Child:
    child = Child(log.stem, [sys.executable, *args], log)
    child.start()
    return child


def _measure(
    endpoint: str, robots: int, seconds: float, startup_s: float,
    procs: list[Child] | None = None, per_agent: int = 1,
) -> float:  # fmt: skip
    """Mean ticks/s reported by the world's status once all robots joined. A swarm that does
    not come up by `startup_s` (or, given its `procs`, loses one on the way) is a
    RuntimeError that says how many robots joined and, given `procs`, the last log lines of
    every process that exited and of the first agents that did not join (`_not_up`)."""
    procs = procs or []
    q: queue.SimpleQueue = queue.SimpleQueue()
    session = znode.open_session(znode.SessionOptions("client", connect=(endpoint,)))
    try:
        sub = session.declare_subscriber(Keys(RUN_ID).status, lambda s: q.put(s.payload.to_bytes()))
        deadline = time.monotonic() + startup_s
        start = status = None
        while True:
            try:
                status = codec.decode(
                    q.get(timeout=max(0.1, deadline - time.monotonic())), "status"
                )
            except queue.Empty:
                raise RuntimeError(_not_up(procs, status, robots, per_agent)) from None
            assert isinstance(status, WorldStatus)
            if start is None and len(status.robot_ids) >= robots:
                start = (time.monotonic(), status.tick)
            elif start is not None and time.monotonic() - start[0] >= seconds:
                elapsed = time.monotonic() - start[0]
                sub.undeclare()
                return (status.tick - start[1]) / elapsed
            if start is None and (time.monotonic() > deadline or not all(p.alive for p in procs)):
                raise RuntimeError(_not_up(procs, status, robots, per_agent))
    finally:
        session.close()


_CONFIG = (
    '[run]\nevaluations = 1000000\nsteps = 2000\nprotocol = "paper"\n[world]\nmode = "isolated"\n'
)


def _start(
    tmpd: Path, endpoint: str, agents: int, per_agent: int, *, null: bool, observer: bool = False
) -> list[Child]:
    """A world, an `observer` if asked (second in the list), and `agents` agent processes of
    `per_agent` robots (null ones: no compute). Real agents are forked by a spawner, as the
    launcher starts them (its process comes last in the list, named "spawner")."""
    cfg = tmpd / "config.toml"
    cfg.write_text(_CONFIG)
    if null:
        world_args = ["-m", "benchmarks.swarm", "null-world", "--listen", endpoint]
    else:
        world_args = [
            "-m",
            "world_server",
            "--run-id",
            RUN_ID,
            "--config",
            str(cfg),
            "--listen",
            endpoint,
            "--snapshot-every",
            "0",
            "--act-timeout",
            "30",
        ]
    procs = [_spawn(world_args, tmpd / "world.log")]
    forker: list[Child] = []
    try:
        wait_ready(procs[0], "READY", 60)
        if observer:
            observer_args = ["-m", "observer", "--run-id", RUN_ID, "--out", str(tmpd / "out")]
            observer_args += ["--config", str(cfg), "--robots", str(agents * per_agent)]
            observer_args += ["--fitness", "curiosity", "--connect", endpoint]
            procs.append(_spawn(observer_args, tmpd / "observer.log"))
            wait_ready(procs[1], "READY", 60)
        real = []
        for i in range(agents):
            first = str(i * per_agent)
            if null:
                args = [
                    "-m",
                    "benchmarks.swarm",
                    "null-agent",
                    "--robot-id",
                    first,
                    "--robots",
                    str(per_agent),
                    "--connect",
                    endpoint,
                ]
                procs.append(_spawn(args, tmpd / f"agent-{i}.log"))
            else:
                args = [
                    "-m",
                    "robot_agent",
                    "--run-id",
                    RUN_ID,
                    "--robot-id",
                    first,
                    "--robots",
                    str(per_agent),
                    "--fitness",
                    "curiosity",
                    "--config",
                    str(cfg),
                    "--connect",
                    endpoint,
                ]
                real.append(Child(f"agent-{i}", [sys.executable, *args], tmpd / f"agent-{i}.log"))
        spawner = agent_spawner("fork", real, tmpd, startup_timeout_s=120)
        if spawner is not None:
            forker = [spawner.child]
            spawner.start()
        for agent in real:
            agent.start()
            procs.append(agent)
    except BaseException:
        stop_all(procs[::-1] + forker, grace_s=15)
        raise
    return procs + forker


def bench_point(agents: int, per_agent: int, *, null: bool, seconds: float = 8.0) -> float:
    """Robot-steps/s of A agents x K robots in lockstep (`null`: the Zenoh ceiling)."""
    endpoint = _free_endpoint()
    robots = agents * per_agent
    with tempfile.TemporaryDirectory() as tmp:
        procs = _start(Path(tmp), endpoint, agents, per_agent, null=null)
        try:
            ticks = _measure(
                endpoint, robots, seconds, 60 + 0.5 * agents, procs=procs, per_agent=per_agent
            )
            return ticks * robots
        finally:
            stop_all(procs[::-1], grace_s=15)


SWARM_POINTS = ((1, 1), (8, 1), (32, 1), (64, 1), (2, 64), (8, 16))


def swarm_rows(quick: bool):
    points = SWARM_POINTS[:2] if quick else SWARM_POINTS
    seconds = 3.0 if quick else 8.0
    for agents, k in points:
        n = agents * k
        ceiling = bench_point(agents, k, null=True, seconds=seconds)
        yield {
            "bench": "zenoh-ceiling",
            "n": n,
            "agents": agents,
            "robot_steps_per_s": round(ceiling),
        }
        real = bench_point(agents, k, null=False, seconds=seconds)
        yield {
            "bench": "swarm",
            "n": n,
            "agents": agents,
            "robot_steps_per_s": round(real),
            "of_ceiling": f"{100 * real / ceiling:.0f}%",
        }


def _rss_mb(pid: int) -> float:
    """Resident memory of a process, from /proc (Linux)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def _pss_uss_mb(pid: int) -> tuple[float, float]:
    """(PSS, USS) of a process in MB, from /proc/PID/smaps_rollup (Linux): PSS shares each
    shared page among the processes that map it, so the PSS of all processes sums to what
    they hold together; USS is the memory only this process holds."""
    pss = uss = 0
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            name, _, rest = line.partition(":")
            if name == "Pss":
                pss = int(rest.split()[0])
            elif name in ("Private_Clean", "Private_Dirty"):
                uss += int(rest.split()[0])
    except OSError:
        return float("nan"), float("nan")
    return pss / 1024, uss / 1024


def _memory(procs: list) -> dict:
    """PSS and USS of the world, the observer, the agents (mean) and the spawner that forked
    them, and the total PSS of them all."""
    mem = [_pss_uss_mb(p.proc.pid) for p in procs]
    agents = np.array([m for m, p in zip(mem, procs, strict=True) if p.name.startswith("agent")])
    spawner = [m[0] for m, p in zip(mem, procs, strict=True) if p.name == "spawner"]
    return {
        "pss_total_mb": round(sum(m[0] for m in mem)),
        "pss_world_mb": round(mem[0][0]),
        "pss_observer_mb": round(mem[1][0]),
        "pss_spawner_mb": round(spawner[0]) if spawner else 0,
        "pss_agent_mb_mean": round(float(agents[:, 0].mean())),
        "uss_agent_mb_mean": round(float(agents[:, 1].mean())),
        "uss_world_mb": round(mem[0][1]),
    }


def _not_up(
    procs: list[Child], status, robots: int, per_agent: int = 1, *, what: str = "the swarm",
    show: int = 3,
) -> str:  # fmt: skip
    """Why a swarm did not come up: how many robots joined (by the world's last status, if
    one came), the end of the log of every process that exited, and, if none did, of the
    first `show` agents whose robots had not joined (agent ``agent-i`` hosts robots
    ``i * per_agent`` ..)."""
    if status is None:
        lines = [f"{what} did not come up: no status from the world"]
    else:
        lines = [f"{what} did not come up: {len(status.robot_ids)} of {robots} robots joined"]
    exited = [p for p in procs if not p.alive]
    for p in exited:
        lines.append(f"{p.name} exited ({p.proc.returncode}): " + " | ".join(_tail(p)))
    if not exited and status is not None:
        joined = set(status.robot_ids)
        missing = sorted({r // per_agent for r in range(robots) if r not in joined})
        by_name = {p.name: p for p in procs}
        for i in missing[:show]:
            if (p := by_name.get(f"agent-{i}")) is not None:
                lines.append(f"{p.name} has not joined: " + " | ".join(_tail(p)))
    return "\n".join(lines)


def _tail(child: Child, n: int = 5) -> list[str]:
    try:
        return child.log.read_text(errors="replace").splitlines()[-n:]
    except OSError:
        return ["(no log)"]


def soak_rows(quick: bool, *, agents: int = 128, minutes: float = 10.0):
    """128 agent processes in lockstep for 10 minutes: ticks/s over time, memory of every
    process at start and end, dropped messages, tick latency p50/p99.

    The observer runs too, as in a real run: without it the world and the agents would keep
    every trace and report for it (bounded, by design), and their memory would grow with that
    store instead of showing a leak. The agents are forked by a spawner, as the launcher
    starts them; its own memory is in the total (`_memory`).
    """
    if quick:
        agents, minutes = 8, 0.5
    endpoint = _free_endpoint()
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        procs = _start(tmpd, endpoint, agents, 1, null=False, observer=True)
        try:
            q: queue.SimpleQueue = queue.SimpleQueue()
            session = znode.open_session(znode.SessionOptions("client", connect=(endpoint,)))
            sub = session.declare_subscriber(
                Keys(RUN_ID).status, lambda s: q.put(s.payload.to_bytes())
            )
            started = None
            deadline = time.monotonic() + 600
            samples = []
            while True:
                status = codec.decode(q.get(timeout=60), "status")
                now = time.monotonic()
                if started is None:
                    if len(status.robot_ids) >= agents:
                        started = now
                        rss0 = [_rss_mb(p.proc.pid) for p in procs]
                        mem0 = _memory(procs)
                        tick0 = status.tick
                    elif now > deadline or not all(p.alive for p in procs):
                        raise RuntimeError(_not_up(procs, status, agents, what="the soak swarm"))
                    continue
                samples.append((now - started, status))
                if len(samples) % 10 == 0 or now - started >= minutes * 60:
                    yield {
                        "bench": "soak",
                        "t_s": round(now - started),
                        "ticks_per_s": round(status.ticks_per_s, 1),
                        "robot_steps_per_s": round(status.ticks_per_s * agents),
                        "tick_ms_p50": round(status.tick_ms_p50, 2),
                        "tick_ms_p99": round(status.tick_ms_p99, 2),
                        "drops": sum(status.drops.values()),
                    }
                if now - started >= minutes * 60:
                    break
            rss1 = [_rss_mb(p.proc.pid) for p in procs]
            mem1 = _memory(procs)
            growth = [100 * (b - a) / a for a, b in zip(rss0, rss1, strict=True) if a > 0]
            elapsed = samples[-1][0]
            last = samples[-1][1]
            p50s = [s.tick_ms_p50 for _, s in samples]
            p99s = [s.tick_ms_p99 for _, s in samples]
            sub.undeclare()
            session.close()
            yield {
                "bench": "soak-summary",
                "agents": agents,
                "minutes": round(elapsed / 60, 1),
                "ticks_per_s": round((last.tick - tick0) / elapsed, 1),
                "robot_steps_per_s": round((last.tick - tick0) / elapsed * agents),
                "rss_world_mb": f"{rss0[0]:.0f}->{rss1[0]:.0f}",
                "rss_observer_mb": f"{rss0[1]:.0f}->{rss1[1]:.0f}",
                "rss_agent_mb_mean": f"{np.mean(rss0[2 : 2 + agents]):.0f}->"
                f"{np.mean(rss1[2 : 2 + agents]):.0f}",
                "rss_growth_max_pct": round(max(growth), 2),
                **{f"{k}_start": v for k, v in mem0.items()},
                **{f"{k}_end": v for k, v in mem1.items()},
                "drops": sum(last.drops.values()),
                "drops_by_kind": dict(sorted(last.drops.items())),
                "tick_ms_p50": round(float(np.median(p50s)), 2),
                "tick_ms_p99": round(float(np.max(p99s)), 2),
            }
        finally:
            stop_all(procs[::-1], grace_s=15)


# -- the null processes ----------------------------------------------------------------------
def null_world(endpoint: str) -> None:
    """Router; per tick one Sense per agent out, one Act per agent back; nothing computed."""
    keys = Keys(RUN_ID)
    session = znode.open_session(znode.SessionOptions("router", listen=(endpoint,)))
    events: queue.SimpleQueue = queue.SimpleQueue()
    agents: dict[str, tuple[int, ...]] = {}

    def on_alive(sample: zenoh.Sample) -> None:
        events.put(("alive", sample.kind, str(sample.key_expr)))

    def on_act(sample: zenoh.Sample) -> None:
        events.put(("act", str(sample.key_expr), None))

    # kept in variables: a declared entity lives as long as its Python object
    alive_sub = session.liveliness().declare_subscriber(
        keys.all_agents_alive, on_alive, history=True
    )
    act_sub = session.declare_subscriber(keys.all_acts, on_act)
    status_pub = session.declare_publisher(keys.status)
    pubs: dict[str, zenoh.Publisher] = {}
    payloads: dict[str, bytes] = {}
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda s, f: stop.update(flag=True))
    print("READY", flush=True)
    tick, last, last_tick = 0, time.monotonic(), 0
    try:
        while not stop["flag"]:
            while True:
                try:
                    kind, a, b = events.get_nowait()
                except queue.Empty:
                    break
                if kind == "alive":
                    agent_id, robots = keys.parse_agent_alive(b)
                    if a == zenoh.SampleKind.PUT:
                        agents[agent_id] = robots
                        pubs[agent_id] = session.declare_publisher(keys.sense(agent_id))
                        k = len(robots)
                        payloads[agent_id] = codec.encode(
                            Sense(0, robots, np.ones((k, 8)), np.zeros(k), np.zeros(k))
                        )
                    else:
                        agents.pop(agent_id, None)
            if agents:
                for agent_id in agents:
                    pubs[agent_id].put(payloads[agent_id])
                waiting = set(agents)
                while waiting and not stop["flag"]:
                    try:
                        kind, a, b = events.get(timeout=1.0)
                    except queue.Empty:
                        break
                    if kind == "act":
                        waiting.discard(keys.agent_of(a, "act"))
                    else:
                        events.put((kind, a, b))
                        break
                tick += 1
            else:
                time.sleep(0.01)
            now = time.monotonic()
            if now - last >= 1.0:
                robots = tuple(r for rs in agents.values() for r in rs)
                status_pub.put(
                    codec.encode(
                        WorldStatus(
                            tick,
                            robots,
                            tuple(agents),
                            (tick - last_tick) / (now - last),
                            "null",
                            {},
                        )
                    )
                )
                last, last_tick = now, tick
    finally:
        del alive_sub, act_sub
        session.close()


def null_agent(endpoint: str, first: int, k: int) -> None:
    keys = Keys(RUN_ID)
    session = znode.open_session(znode.SessionOptions("client", connect=(endpoint,), lease_ms=1000))
    robots = tuple(range(first, first + k))
    agent_id = f"agent-{first}"
    sub = session.declare_subscriber(keys.sense(agent_id), zenoh.handlers.FifoChannel(256))
    pub = session.declare_publisher(
        keys.act(agent_id), congestion_control=zenoh.CongestionControl.BLOCK
    )
    payload = codec.encode(
        Act(
            0,
            robots,
            np.zeros((k, 2)),
            np.zeros(k, np.int64),
            np.zeros(k, np.int64),
            np.zeros(k, bool),
        )
    )
    token = session.liveliness().declare_token(keys.agent_alive(agent_id, robots))
    signal.signal(signal.SIGINT, lambda s, f: session.close())
    try:
        while True:
            sub.recv()
            pub.put(payload)
    except zenoh.ZError:
        pass  # the session was closed by SIGINT
    finally:
        del token
        with contextlib.suppress(zenoh.ZError):
            session.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.swarm")
    sub = p.add_subparsers(dest="role", required=True)
    w = sub.add_parser("null-world")
    w.add_argument("--listen", required=True)
    a = sub.add_parser("null-agent")
    a.add_argument("--connect", required=True)
    a.add_argument("--robot-id", type=int, required=True)
    a.add_argument("--robots", type=int, default=1)
    args = p.parse_args(argv)
    if args.role == "null-world":
        null_world(args.listen)
    else:
        null_agent(args.connect, args.robot_id, args.robots)
    return 0


if __name__ == "__main__":
    sys.exit(main())
