"""``deploy/launch_swarm.sh --role agents``: the agents of a run whose world is on another host.

The world role (``--role world``, in `operations.launch`) starts the world server and the
observer and prints the command to run here. This role starts one agent process per K robots
of ``--robot-ids``, each connecting to ``--connect`` (retrying until ``--connect-timeout``,
so this host may start before the world's), fetching the run's config from the world, and
checkpointing under ``--out`` (a directory of this host's). It supervises them as the
all-in-one launcher does (an agent that crashes is started again and resumes from its
checkpoint) and exits when its robots are done: 0 if every agent finished, 1 otherwise. Ctrl-C
stops the agents it started, by pid.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import time
from pathlib import Path

from operations.processes import Child, agent_spawner, stop_all, tend_agents
from operations.secure import check_secret_modes
from swarm_protocol.errors import ConfigError
from swarm_protocol.keys import MAX_ROBOT_ID, agent_id_of, check_id

_RANGE = re.compile(r"^(\d+)(?:-(\d+))?$")


def parse_robot_ids(spec: str) -> list[int]:
    """``0-3`` or ``0,1,6-7`` -> the sorted robot ids; a bad spec is a `ConfigError`."""
    ids: set[int] = set()
    for part in spec.split(","):
        m = _RANGE.match(part.strip())
        if m is None:
            raise ConfigError(f"--robot-ids {spec!r}: {part!r} is not an id or a range a-b")
        lo, hi = int(m[1]), int(m[2] if m[2] is not None else m[1])
        if hi < lo or hi >= MAX_ROBOT_ID:
            raise ConfigError(f"--robot-ids {spec!r}: bad range {part!r}")
        ids.update(range(lo, hi + 1))
    return sorted(ids)


def host_plan(robot_ids: list[int], k: int) -> dict[str, tuple[int, ...]]:
    """This host's agents: consecutive runs of K ids each, named after their first robot (as
    `swarm_protocol.keys.agent_plan` names a one-host run's)."""
    if k < 1:
        raise ConfigError(f"--robots-per-agent must be >= 1, got {k}")
    plan = {}
    for i in range(0, len(robot_ids), k):
        chunk = tuple(robot_ids[i : i + k])
        if len(chunk) != k or chunk != tuple(range(chunk[0], chunk[0] + k)):
            raise ConfigError(
                f"--robot-ids: {list(chunk)} are not {k} consecutive robots; give ids that "
                f"split into agents of --robots-per-agent {k}"
            )
        plan[agent_id_of(chunk[0])] = chunk
    return plan


def run_agents(args: argparse.Namespace) -> int:
    if args.agents is not None:
        raise ConfigError("--role agents takes no N: give --robot-ids")
    if args.robot_ids is None:
        raise ConfigError("--role agents needs --robot-ids (e.g. 0-3)")
    if args.run_id is None:
        raise ConfigError("--role agents needs --run-id (the world role prints it)")
    run_id = check_id(args.run_id, "run id")
    plan = host_plan(parse_robot_ids(args.robot_ids), args.robots_per_agent or 1)
    secure = args.secure
    if secure is not None:
        missing = [a for a in plan if not (secure / f"{a}.json5").exists()]
        if missing:
            raise ConfigError(
                f"{secure}: no credentials for {', '.join(missing)} (copy them from the "
                f"directory python -m experiments secure wrote)"
            )
        check_secret_modes(secure)
    elif args.connect is None:
        raise ConfigError("--role agents needs --connect tcp/ADDR:PORT (the world's endpoint)")
    if args.connect_timeout < 0:
        raise ConfigError(f"--connect-timeout must be >= 0, got {args.connect_timeout}")
    out = args.out or Path("runs") / f"agents-{run_id}"
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    py = sys.executable

    def zenoh_args(agent_id: str) -> list[str]:
        if secure is not None:
            return ["--zenoh-config", str(secure / f"{agent_id}.json5")]
        return ["--connect", args.connect]

    def agent_cmd(agent_id: str, robots: tuple[int, ...]) -> list[str]:
        return [
            py, "-m", "robot_agent", "--run-id", run_id,
            "--robot-id", str(robots[0]), "--robots", str(len(robots)),
            "--checkpoint-dir", str(out), "--observer-wait", str(args.observer_wait),
            "--agent-id", agent_id, "--connect-timeout", str(args.connect_timeout),
            *zenoh_args(agent_id),
        ]  # fmt: skip

    agents = [Child(a, agent_cmd(a, ids), logs / f"{a}.log") for a, ids in plan.items()]
    spawner = agent_spawner(args.agent_start, agents, logs, args.startup_timeout)
    robots = [r for ids in plan.values() for r in ids]
    print(
        f"agents for robots {args.robot_ids} of run {run_id}: {len(agents)} processes, "
        f"connecting to {args.connect or secure}; checkpoints and logs in {out}",
        file=sys.stderr,
    )
    stop = {"flag": False}
    previous = signal.signal(signal.SIGINT, lambda s, f: stop.update(flag=True))
    signal.signal(signal.SIGTERM, lambda s, f: stop.update(flag=True))
    kernels = Child("compile", [py, "-m", "experiments", "compile"], logs / "compile.log")
    complete = False
    try:
        kernels.start()  # numba's cache filled once, not by every agent at once
        while kernels.alive and not stop["flag"]:
            time.sleep(0.1)
        if spawner is not None:
            spawner.start()
        for a in agents:
            a.start()
        complete = supervise_agents(agents, args, stop)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
    finally:
        stop_all([*agents, *([spawner.child] if spawner is not None else []), kernels])
        signal.signal(signal.SIGINT, previous)
    state = "complete" if complete else "INCOMPLETE"
    print(
        f"agents {state}: robots {robots[0]}-{robots[-1]} ({len(robots)}), {out}", file=sys.stderr
    )
    return 0 if complete else 1


def supervise_agents(agents: list[Child], args: argparse.Namespace, stop: dict) -> bool:
    """Until every agent has finished (exit 0): restart the ones that fail; True if all did."""
    said = time.monotonic()
    while not stop["flag"]:
        for a in tend_agents(agents, restart=args.restart, max_restarts=args.max_restarts):
            print(f"{a.name} finished", file=sys.stderr)
        if all(a.finished for a in agents):
            return True
        if time.monotonic() - said > 5.0:
            said = time.monotonic()
            done = sum(a.finished for a in agents)
            print(f"{done}/{len(agents)} agents done", file=sys.stderr)
        time.sleep(0.1)
    return False
