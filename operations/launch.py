"""``python -m experiments swarm N``: start a swarm, supervise it, stop it, leave a run dir.

What ``deploy/launch_swarm.sh N`` runs after building ``.venv``. It writes the run directory
(``config.toml`` with everything needed to rerun it), starts the world server (the Zenoh
router, on a free loopback port unless ``--listen`` says otherwise), the observer and N
agent processes of K robots each (``--robots-per-agent``; forked by a spawner that has
loaded the agent's code and kernels once, so that they share that memory, unless
``--agent-start exec``: `robot_agent.spawner`), waits until every robot has joined, and
then supervises: an agent that crashes is started again and resumes from its checkpoint
(``--restart on-failure``, the default). The run ends when every robot has completed its
evaluations, or on Ctrl-C; then every child process this launcher started, and only those,
is stopped by pid. The exit status says whether the run completed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from tqdm import tqdm

from experiments.config import ExperimentConfig, load_config, to_toml
from experiments.provenance import check_directory, meta_table
from operations.processes import (
    Child,
    agent_spawner,
    free_port,
    stop_all,
    tend_agents,
    wait_ready,
)
from operations.secure import GRANTS_FILE, check_secret_modes
from operations.viewer import start_viewer
from robot_agent.fitness import FITNESSES
from swarm_protocol import codec
from swarm_protocol import node as znode
from swarm_protocol.errors import ConfigError, MessageError
from swarm_protocol.files import EXIT_WRITE_FAILED, write_atomic
from swarm_protocol.grants import Grants
from swarm_protocol.keys import Keys, agent_plan, check_id
from swarm_protocol.messages import ObserverProgress, WorldStatus
from swarm_protocol.served import SMS_EVERY, sms_every
from world_server.arena import load_arena

EXTRA_TABLES = ("swarm", "meta")
# once every agent has finished (they wait --observer-wait for the observer's word first),
# how long the observer still gets to write its last rows before the run ends INCOMPLETE
# (--observer-grace)
OBSERVER_GRACE_S = 15.0
# and, every row written, how long it gets to close its files and its viewer's stream
OBSERVER_CLOSE_S = 120.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "swarm",
        help="launch a networked swarm (deploy/launch_swarm.sh)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "agents",
        type=int,
        nargs="?",
        default=None,
        help="N, the number of agent processes (roles all and world)",
    )
    p.add_argument(
        "--role",
        choices=("all", "world", "agents"),
        default="all",
        help="all: the whole swarm on this host (default); world: the world server and the "
        "observer of a run over several hosts; agents: agents for --robot-ids of such a run",
    )
    p.add_argument(
        "--robot-ids",
        default=None,
        metavar="IDS",
        help="role agents: the robots this host runs, e.g. 0-3 or 0,1,6-7",
    )
    p.add_argument(
        "--connect",
        default=None,
        metavar="ENDPOINT",
        help="role agents: the world's endpoint, e.g. tcp/192.168.1.10:7447",
    )
    p.add_argument(
        "--run-id",
        default=None,
        help="role agents: the run's id, as the world role prints it (role world: default "
        "the name of --out)",
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="role agents: how long an agent keeps trying to reach the world (default 60)",
    )
    p.add_argument("--arena", default=None, help="hard (default), medium or an arena file")
    p.add_argument("--fitness", default=None, choices=sorted(FITNESSES), help="default curiosity")
    p.add_argument("--mode", choices=("shared", "isolated"), default=None, help="default shared")
    p.add_argument(
        "--protocol", choices=("paper", "embodied"), default=None, help="default embodied"
    )
    p.add_argument(
        "--clock", choices=("lockstep", "realtime"), default=None, help="default lockstep"
    )
    p.add_argument(
        "--inherit",
        choices=("lineage", "robot", "swarm"),
        default=None,
        help="discovery inheritance (default lineage)",
    )
    p.add_argument("--robots-per-agent", type=int, default=None, help="K (default 1)")
    p.add_argument("--evaluations", type=int, default=None, help="per robot (default 20)")
    p.add_argument("--steps", type=int, default=None, help="T (default 500)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--config", type=Path, default=None, help="TOML overriding model numbers")
    p.add_argument("--out", type=Path, default=None, help="run directory (runs/swarm-<date>)")
    p.add_argument("--restart", choices=("on-failure", "never"), default="on-failure")
    p.add_argument("--max-restarts", type=int, default=20, help="per agent")
    p.add_argument(
        "--listen",
        default=None,
        help="world endpoint (default: a free loopback port); agents on other hosts connect to it",
    )
    p.add_argument("--rate", type=float, default=50.0, help="realtime ticks per second")
    p.add_argument(
        "--act-timeout",
        type=float,
        default=1.0,
        help="lockstep: seconds the world waits for an agent before leaving it out",
    )
    p.add_argument(
        "--own-shard-robots",
        type=int,
        default=None,
        metavar="K",
        help="isolated arena: the world steps an agent of K robots or more on its own, as soon "
        "as its act is in (default: the world server's, 32)",
    )
    p.add_argument("--startup-timeout", type=float, default=120.0, help="seconds")
    p.add_argument(
        "--agent-start",
        choices=("fork", "exec"),
        default="fork",
        help="fork: agents forked from one process that has loaded the agent's code and "
        "kernels, sharing that memory (default; robot_agent/spawner.py); exec: each agent a "
        "python of its own",
    )
    p.add_argument(
        "--observer-wait",
        type=float,
        default=120.0,
        help="seconds finished agents wait for the observer to write their last reports; "
        "an observer still short of rows --observer-grace seconds later ends the run INCOMPLETE",
    )
    p.add_argument(
        "--observer-grace",
        type=float,
        default=OBSERVER_GRACE_S,
        help=f"seconds (default {OBSERVER_GRACE_S:g})",
    )
    p.add_argument(
        "--record-sms-every",
        type=int,
        default=None,
        metavar="E",
        help="every E evaluations the recording shows each robot's trajectory coloured by "
        "the sensori-motor state of each step, and its table of states (default 10; 0: never)",
    )
    p.add_argument(
        "--viewer",
        action="store_true",
        help="also stream the recording live to a Rerun viewer started for it (it stays open "
        "after the run; without a display the recording goes to the file only)",
    )
    p.add_argument(
        "--viewer-url",
        default=None,
        metavar="URL",
        help="stream the recording to the Rerun viewer already listening there, e.g. "
        "rerun+http://127.0.0.1:9876/proxy (implies --viewer; the file is written too)",
    )
    p.add_argument("--force", action="store_true", help="overwrite a different run")
    p.add_argument(
        "--secure",
        type=Path,
        default=None,
        metavar="DIR",
        help="TLS + passwords + access control from DIR (python -m experiments "
        "secure N [--robots-per-agent K] --out DIR)",
    )
    p.set_defaults(run=run)


def resolve(args: argparse.Namespace) -> tuple[ExperimentConfig, dict]:
    cfg, extras = load_config(args.config, extra_sections=EXTRA_TABLES)
    saved = extras.get("swarm", {})

    def pick(name: str, default: object) -> object:  # command line > --config file > default
        value = getattr(args, name)
        return value if value is not None else saved.get(name, default)

    swarm: dict = {
        "agents": args.agents,
        "fitness": pick("fitness", "curiosity"),
        "clock": pick("clock", "lockstep"),
        "robots_per_agent": pick("robots_per_agent", 1),
        "record_sms_every": pick("record_sms_every", SMS_EVERY),
    }
    sms_every({"swarm": swarm})  # an integer >= 0, or a ConfigError naming the key
    run_defaults = {"evaluations": 20, "steps": 500, "protocol": "embodied"}
    if args.config is None or "run" not in tomllib.loads(args.config.read_text()):
        cfg = cfg.replace("run", **run_defaults)
        cfg = cfg.replace("world", mode="shared")
    cfg = cfg.replace(
        "run",
        evaluations=args.evaluations,
        steps=args.steps,
        seed=args.seed,
        protocol=args.protocol,
    )
    cfg = cfg.replace("world", arena=args.arena, mode=args.mode)
    if args.inherit:
        disc = cfg.fitness.discovery
        import dataclasses

        cfg = dataclasses.replace(
            cfg,
            fitness=dataclasses.replace(
                cfg.fitness, discovery=dataclasses.replace(disc, inherit=args.inherit)
            ),
        )
    if args.agents < 1 or swarm["robots_per_agent"] < 1:
        raise ConfigError("N and --robots-per-agent must be >= 1")
    if args.own_shard_robots is not None and args.own_shard_robots < 1:
        raise ConfigError(f"--own-shard-robots must be >= 1, got {args.own_shard_robots}")
    if not args.observer_grace >= 0:
        raise ConfigError(f"--observer-grace must be >= 0 seconds, got {args.observer_grace}")
    if swarm["fitness"] not in FITNESSES:
        raise ConfigError(f"unknown fitness {swarm['fitness']!r}")
    # what the world must send (novelty needs positions): in the config it serves
    swarm["send_position"] = FITNESSES[swarm["fitness"]][0].uses_position
    load_arena(cfg.world.arena)  # a bad arena fails here, with its loader's message
    return cfg, swarm


def prepare(out: Path, cfg: ExperimentConfig, swarm: dict, force: bool) -> bool:
    path = out / "config.toml"
    if (out / "visits").is_dir() or (out / "checkpoints").is_dir():
        raise ConfigError(
            f"{out} was written by an older curiosity-swarm (visits/ and checkpoints/ instead "
            "of one run directory per robot, <arena>/<fitness>/run-<NN>); it cannot be "
            "resumed by this version: choose another --out"
        )
    new = tomllib.loads(to_toml(cfg, swarm=swarm))
    state, _ = check_directory(out, "config.toml", new, force=force, what="run")
    if state == "resume":
        return True
    n = swarm["agents"] * swarm["robots_per_agent"]
    path.write_text(to_toml(cfg, swarm=swarm, meta=meta_table(cfg.run.seed, n)))
    return False


def check_secure(secure: Path, plan: dict[str, tuple[int, ...]]) -> str:
    """Refuse a secured deployment that cannot run this swarm safely, before anything starts:
    returns the endpoint its agents connect to."""
    if not (secure / "world.json5").exists():
        raise ConfigError(
            f"{secure}: no world.json5 (make one with python -m experiments "
            f"secure N --out {secure})"
        )
    check_secret_modes(secure)
    grants = Grants.load(secure / GRANTS_FILE)
    for agent_id, robots in plan.items():
        if tuple(grants.agents.get(agent_id, ())) != robots:
            granted = list(grants.agents.get(agent_id, ()))
            raise ConfigError(
                f"{secure} grants {agent_id} robots {granted}, this run gives it "
                f"{list(robots)}: make the deployment for this swarm with python -m "
                f"experiments secure N --robots-per-agent {len(robots)} --out {secure}"
            )
    return (secure / "endpoint.txt").read_text().strip()


def run(args: argparse.Namespace) -> int:
    if args.role == "agents":
        from operations.roles import run_agents

        return run_agents(args)
    if args.agents is None:
        raise ConfigError(f"--role {args.role} needs N, the number of agent processes")
    for option in ("robot_ids", "connect"):
        if getattr(args, option) is not None:
            flag = "--" + option.replace("_", "-")
            raise ConfigError(f"{flag} is for --role agents; the world role uses --listen")
    cfg, swarm = resolve(args)
    k, n = swarm["robots_per_agent"], swarm["agents"]
    plan = agent_plan(n, k)
    secure = args.secure
    endpoint = check_secure(secure, plan) if secure is not None else None
    out = args.out or Path("runs") / time.strftime("swarm-%Y%m%d-%H%M%S")
    resumed = prepare(out, cfg, swarm, args.force)
    run_id = (
        args.run_id or "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in out.name)[:64]
    )
    check_id(run_id, "run id")
    if endpoint is None:
        endpoint = args.listen or f"tcp/127.0.0.1:{free_port()}"
    hosted = args.role == "all"  # the world role leaves the agents to other hosts

    def zenoh_args(user: str, role: str) -> list[str]:
        """How a child reaches the router: its secured config, or the loopback endpoint."""
        if secure is not None:
            return ["--zenoh-config", str(secure / f"{user}.json5")]
        return ["--listen" if role == "router" else "--connect", endpoint]

    py = sys.executable
    config = str(out / "config.toml")
    logs = out / "logs"
    viewer_url = args.viewer_url
    if args.viewer and not viewer_url:
        viewer_url = start_viewer(out / "recording.rrd")
    uses_position = FITNESSES[swarm["fitness"]][0].uses_position
    world_cmd = [
        py,
        "-m",
        "world_server",
        "--run-id",
        run_id,
        "--config",
        config,
        "--clock",
        swarm["clock"],
        "--rate",
        str(args.rate),
        "--act-timeout",
        str(args.act_timeout),
        *zenoh_args("world", "router"),
        *(["--send-position"] if uses_position else []),
        *(["--own-shard-robots", str(args.own_shard_robots)] if args.own_shard_robots else []),
        *(["--grants", str(secure / GRANTS_FILE)] if secure is not None else []),
        "--keep-dir",
        str(out),
    ]
    # the robots begin together, however long each agent takes to load; a restarted world
    # goes on with whoever is there
    first = ["--start-robots", str(n * k), "--start-timeout", str(args.startup_timeout)]
    world = Child("world", world_cmd + first, logs / "world.log", restart_cmd=world_cmd)
    observer = Child(
        "observer",
        [
            py,
            "-m",
            "observer",
            "--run-id",
            run_id,
            "--out",
            str(out),
            "--config",
            config,
            "--robots",
            str(n * k),
            *zenoh_args("observer", "client"),
            *(["--viewer-url", viewer_url] if viewer_url else []),
        ],
        logs / "observer.log",
    )
    agents = [
        Child(
            agent_id,
            [
                py,
                "-m",
                "robot_agent",
                "--run-id",
                run_id,
                "--robot-id",
                str(robots[0]),
                "--robots",
                str(len(robots)),
                "--fitness",
                swarm["fitness"],
                "--config",
                config,
                "--checkpoint-dir",
                str(out),
                "--observer-wait",
                str(args.observer_wait),
                "--agent-id",
                agent_id,
                *zenoh_args(agent_id, "client"),
            ],
            logs / f"{agent_id}.log",
        )
        for agent_id, robots in plan.items()
        if hosted
    ]
    spawner = agent_spawner(args.agent_start, agents, logs, args.startup_timeout)
    forker = [spawner.child] if spawner is not None else []  # stopped after its agents
    children = [world, observer, *agents, *forker]

    def record_pids() -> None:  # who to stop, for a user or a test, should this process die
        pids = {c.name: c.proc.pid for c in children if c.proc is not None}
        info = {"launcher": os.getpid(), "endpoint": endpoint, "run_id": run_id, "children": pids}
        write_atomic(out / "pids.json", json.dumps(info).encode())

    for c in children:
        c.on_start = record_pids
    print(
        f"{'resuming' if resumed else 'starting'} {out}: {n} agents x {k} robots, "
        f"{cfg.world.arena} ({cfg.world.mode}), {swarm['fitness']}, {cfg.run.protocol}, "
        f"{swarm['clock']}, {cfg.run.evaluations} evaluations x {cfg.run.steps} steps",
        file=sys.stderr,
    )
    stop_requested = {"flag": False}
    previous = signal.signal(signal.SIGINT, lambda s, f: stop_requested.update(flag=True))
    signal.signal(signal.SIGTERM, lambda s, f: stop_requested.update(flag=True))
    complete = False
    # numba's disk cache filled once, beside the world's start, rather than by every agent
    # at once on a fresh install (experiments/kernels.py)
    kernels = Child("compile", [py, "-m", "experiments", "compile"], logs / "compile.log")
    try:
        if hosted:
            kernels.start()
        world.start()
        wait_ready(world, "READY", args.startup_timeout)
        observer.start()
        wait_ready(observer, "READY", args.startup_timeout)
        if not hosted:
            print(agents_command(endpoint, run_id, n * k, k, secure), file=sys.stderr)
        wait_compiled(kernels, args.startup_timeout)
        if spawner is not None:
            spawner.start()
        for a in agents:
            a.start()
        complete = supervise(
            children,
            agents,
            observer,
            out,
            run_id,
            endpoint,
            n * k,
            cfg.run.evaluations,
            args,
            stop_requested,
        )
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
    except OSError as exc:  # our own pids.json, or a restarted child's log, on a full disk
        print(
            f"error: the launcher could not write ({exc}): disk full or unwritable run "
            f"directory; the checkpoints written so far are intact, rerun the same command "
            f"to resume",
            file=sys.stderr,
        )
    finally:
        stop_all([*agents, *forker, observer, world, *([kernels] if hosted else [])])
        signal.signal(signal.SIGINT, previous)
    state = "complete" if complete else "INCOMPLETE"
    print(f"run {state}: {out}", file=sys.stderr)
    print(f"  results: {out}/evaluations.csv, {out}/summary.json", file=sys.stderr)
    print(f"  view:    rerun {out}/recording*.rrd", file=sys.stderr)
    print(out)
    return 0 if complete else 1


def agents_command(endpoint: str, run_id: str, robots: int, k: int, secure: Path | None) -> str:
    """What the world role tells the operator to run on the agents' hosts."""
    host = endpoint
    note = ""
    if "0.0.0.0" in endpoint or "[::]" in endpoint:
        note = " (with this host's address in place of the wildcard)"
    last = f"-{robots - 1}" if robots > 1 else ""
    line = (
        f"agents connect to {host}{note}, run id {run_id}: on each agents' host run\n"
        f"  deploy/launch_swarm.sh --role agents --connect {host} --run-id {run_id} "
        f"--robot-ids 0{last}{f' --robots-per-agent {k}' if k > 1 else ''}"
    )
    if secure is not None:
        line += " --secure DIR (that host's files from experiments secure)"
    return line + "\n  (split --robot-ids between hosts as you like)"


def wait_compiled(kernels: Child, timeout_s: float) -> None:
    """Wait for the kernels to be in numba's cache; if that fails, the agents compile them."""
    if kernels.proc is None:
        return
    try:
        code = kernels.proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        code = None
    if code != 0:
        print(
            f"warning: compiling the kernels ahead of the agents did not finish ({code}); "
            f"each agent compiles its own. See {kernels.log}",
            file=sys.stderr,
        )


def restart_or_fail(child: Child, args: argparse.Namespace, what: str) -> None:
    code = child.proc.returncode
    if code == EXIT_WRITE_FAILED:
        raise RuntimeError(
            f"{what} could not write (disk full or unwritable run directory); see {child.log}"
        )
    if args.restart != "on-failure" or child.restarts >= args.max_restarts:
        raise RuntimeError(f"{what} exited with {code}; see {child.log}")
    child.restarts += 1
    print(f"{child.name} exited with {code}; restart {child.restarts}", file=sys.stderr)
    child.start()


def supervise(
    children: list[Child],
    agents: list[Child],
    observer: Child,
    out: Path,
    run_id: str,
    endpoint: str,
    robots: int,
    evaluations: int,
    args: argparse.Namespace,
    stop_requested: dict,
) -> bool:
    """Run until every agent finished and the observer wrote its summary; True if complete."""
    status_q: queue.SimpleQueue = queue.SimpleQueue()
    progress_q: queue.SimpleQueue = queue.SimpleQueue()
    secure = args.secure
    opts = (
        znode.SessionOptions("client", config_file=secure / "monitor.json5")
        if secure
        else znode.SessionOptions("client", connect=(endpoint,))
    )
    session = znode.open_session(opts)
    try:
        sub = session.declare_subscriber(
            Keys(run_id).status, lambda s: status_q.put((time.monotonic(), s.payload.to_bytes()))
        )
        progress_sub = session.declare_subscriber(
            Keys(run_id).observer_progress, lambda s: progress_q.put(s.payload.to_bytes())
        )
        bar = RunProgress(robots * evaluations)
        joined_by = time.monotonic() + args.startup_timeout
        all_joined = False
        agents_done_at = None
        status = None

        def show_status() -> None:
            if status is not None:
                done = sum(a.finished for a in agents)
                bar.status(
                    status.tick, len(status.robot_ids), status.ticks_per_s, done, len(agents)
                )

        def take_statuses() -> WorldStatus | None:
            """Every status that came, each seen (a short run's come close together); the last."""
            nonlocal all_joined
            latest = status
            while True:
                try:
                    at, payload = status_q.get_nowait()
                    latest = codec.decode(payload, "status")
                except queue.Empty:
                    return latest
                except MessageError:
                    continue
                bar.seen(latest.tick, len(latest.robot_ids), at)
                if not all_joined and len(latest.robot_ids) >= robots:
                    all_joined = True
                    print(f"all {robots} robots joined at tick {latest.tick}", file=sys.stderr)

        while not stop_requested["flag"]:
            status = take_statuses()
            while True:
                try:
                    progress = codec.decode(progress_q.get_nowait(), "progress")
                except queue.Empty:
                    break
                except MessageError:
                    continue
                assert isinstance(progress, ObserverProgress)
                bar.written(sum(min(n, evaluations) for n in progress.rows.values()))
            if agents and not all_joined and time.monotonic() > joined_by:
                raise RuntimeError(
                    f"only {0 if status is None else len(status.robot_ids)} of "
                    f"{robots} robots joined within {args.startup_timeout} s"
                )
            if agents and all(a.finished for a in agents) and observer.alive:
                # the agents gave up waiting for the observer: rows are missing for good (or,
                # all written, it is closing its files: a viewer it streams to may hold it up)
                agents_done_at = agents_done_at or time.monotonic()
                written = bar.done >= robots * evaluations
                grace = OBSERVER_CLOSE_S if written else args.observer_grace
                if time.monotonic() - agents_done_at > grace:
                    raise RuntimeError(
                        f"every agent finished, but the observer has reported only "
                        f"{bar.done} of {robots * evaluations} evaluations; see {observer.log}"
                    )
            tend_agents(agents, restart=args.restart, max_restarts=args.max_restarts)
            world = children[0]
            if not world.alive:  # agents and observer reconnect to the restarted router
                restart_or_fail(world, args, "the world server")
            if not observer.alive and observer.proc.returncode != 0:
                restart_or_fail(observer, args, "the observer")  # it resumes its files
            elif not observer.alive:  # exit 0: every robot's evaluations are written
                bar.written(robots * evaluations)
                deadline = time.monotonic() + 30
                for a in agents:
                    if a.alive:
                        try:
                            a.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                        except subprocess.TimeoutExpired:
                            continue
                    a.finished = a.finished or a.proc.returncode == 0
                status = take_statuses()  # the world's last, sent as its agents finished
                show_status()  # the closing line counts the agents that just left
                return observer.proc.returncode == 0 and all(a.finished for a in agents)
            show_status()
            time.sleep(0.1)
        return False
    finally:
        bar.close()
        progress_sub.undeclare()
        sub.undeclare()
        session.close()


class RunProgress:
    """Evaluations written by the observer out of the run's total: a tqdm bar (with the
    time left) on a terminal, a line every 5 s otherwise (logs, CI)."""

    def __init__(self, total: int, *, every_s: float = 5.0) -> None:
        self.total = total
        self.done = 0
        self.every_s = every_s
        self._last = -math.inf  # the first status prints at once, however young the clock
        self._line = ""
        # for the closing line: the run's robots and last tick (its agents leave at the end, and
        # a short run ends within its first second), and when the clock was first seen going
        self._robots = self._agents = self._agents_done = 0
        self._first: tuple[float, int] | None = None
        self._latest: tuple[float, int] | None = None
        self._bar = (
            tqdm(total=total, desc="evaluations written", unit="eval", dynamic_ncols=True)
            if sys.stderr.isatty()
            else None
        )

    def written(self, n: int) -> None:
        if n > self.done and self._bar is not None:
            self._bar.update(n - self.done)
        self.done = max(self.done, n)

    def seen(self, tick: int, robots: int, now: float) -> None:
        """A world status, each one (the closing line's figures), shown or not; `now`: when it
        came (time.monotonic)."""
        self._robots = max(self._robots, robots)
        if robots and self._first is None:
            self._first = (now, tick)
        if self._latest is None or tick > self._latest[1]:
            self._latest = (now, tick)

    def status(self, tick: int, robots: int, ticks_per_s: float, done: int, agents: int) -> None:
        self._agents, self._agents_done = agents, done
        self._line = (
            f"tick {tick}: {robots} robots, {ticks_per_s:.0f} ticks/s, {done}/{agents} agents done"
        )
        if self._bar is not None:
            if time.monotonic() - self._last > 1.0:  # the bar redraws at most once a second
                self._last = time.monotonic()
                self._bar.set_postfix_str(self._line)
        elif time.monotonic() - self._last > self.every_s:
            self._last = time.monotonic()
            print(f"{self._line}, {self.done}/{self.total} evaluations written", file=sys.stderr)

    def closing_line(self) -> str:
        """The run as a whole: its last tick, the most robots it had at once, its mean rate."""
        if self._latest is None:
            return ""
        (t0, tick0), (t1, tick1) = self._first or self._latest, self._latest
        rate = (tick1 - tick0) / (t1 - t0) if t1 > t0 else 0.0
        return (
            f"tick {tick1}: {self._robots} robots, {rate:.0f} ticks/s on average, "
            f"{self._agents_done}/{self._agents} agents done, "
            f"{self.done}/{self.total} evaluations written"
        )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        if line := self.closing_line():
            print(line, file=sys.stderr)
