"""A run over several hosts, on loopback: the launcher's world and agents roles, the config
the world serves, and results that do not depend on the order agents join in."""

import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from operations.processes import free_port
from tests.integration.conftest import ROOT, rows, wait_for

pytestmark = pytest.mark.integration

RUN = ["--evaluations", "3", "--steps", "150", "--mode", "shared", "--protocol", "embodied"]


def _launch(*args, log):
    cmd = [sys.executable, "-m", "experiments", "swarm", *args]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=open(log, "wb"))


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(2)
    for p in procs:
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


def _split_run(tmp_path, name, first, second):
    """World role, then the agents role for robot `first`, and only once its robot joined,
    the agents role for `second`: the evaluation rows of the run."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / name
    world = _launch("2", "--role", "world", "--listen", endpoint, "--out", str(out), *RUN,
                    log=tmp_path / f"{name}-world.err")  # fmt: skip
    procs = [world]
    try:
        world_log = out / "logs" / "world.log"
        wait_for(lambda: world_log.exists() and b"READY" in world_log.read_bytes(), 120, "world")
        for robot in (first, second):
            here = ["--robot-ids", str(robot), "--out", str(tmp_path / f"{name}-{robot}")]
            agents = ["--role", "agents", "--connect", endpoint, "--run-id", name, *here]
            procs.append(_launch(*agents, log=tmp_path / f"{name}-agents-{robot}.err"))
            joined = f"agent agent-{robot} joined".encode()
            wait_for(lambda j=joined: j in world_log.read_bytes(), 120, f"robot {robot}")
        for p in procs:
            assert p.wait(timeout=300) == 0, (tmp_path / f"{name}-world.err").read_text()[-2000:]
    finally:
        _stop(procs)
    err = (tmp_path / f"{name}-world.err").read_text()
    assert f"--role agents --connect {endpoint} --run-id {name} --robot-ids 0-1" in err
    assert "run complete" in err
    log = world_log.read_text()
    assert log.index(f"agent agent-{first} joined") < log.index(f"agent agent-{second} joined")
    return [{k: v for k, v in r.items()} for r in rows(out)]


def test_a_split_shared_run_does_not_depend_on_the_join_order_and_equals_one_host(tmp_path):
    def one_host():  # the same config on one host (the all-in-one launcher)
        out = tmp_path / "one-host"
        done = subprocess.run(
            [sys.executable, "-m", "experiments", "swarm", "2", "--out", str(out), *RUN],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        return rows(out)

    # the three runs at once (each on its own port), as they are mostly waiting
    with ThreadPoolExecutor(3) as pool:
        runs = [
            pool.submit(_split_run, tmp_path, "order-a", 1, 0),
            pool.submit(_split_run, tmp_path, "order-b", 0, 1),
            pool.submit(one_host),
        ]
        one_then_zero, zero_then_one, on_one_host = (r.result() for r in runs)
    assert len(one_then_zero) == 6
    assert one_then_zero == zero_then_one
    assert on_one_host == one_then_zero


def test_an_agent_whose_config_differs_from_the_worlds_refuses_naming_the_keys(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    world_cfg, agent_cfg = tmp_path / "world.toml", tmp_path / "agent.toml"
    world_cfg.write_text("[run]\nevaluations = 3\nsteps = 100\n")
    agent_cfg.write_text("[run]\nevaluations = 5\nsteps = 100\nseed = 2\n")
    world = subprocess.Popen(
        [sys.executable, "-m", "world_server", "--run-id", "cfg", "--config", str(world_cfg),
         "--listen", endpoint],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while b"READY" not in world.stdout.readline():
            assert time.monotonic() < deadline and world.poll() is None
        agent = subprocess.run(
            [sys.executable, "-m", "robot_agent", "--run-id", "cfg", "--robot-id", "0",
             "--fitness", "curiosity", "--config", str(agent_cfg), "--connect", endpoint],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert agent.returncode == 2
        assert "differs from the config the world runs" in agent.stderr
        assert "run.evaluations: 5 here, 3 in the world's" in agent.stderr
        assert "run.seed: 2 here, absent from the world's" in agent.stderr
        # the same node with the world's file, or with none, joins (control)
        fitness_only = subprocess.run(
            [sys.executable, "-m", "robot_agent", "--run-id", "cfg", "--robot-id", "0",
             "--fitness", "curiosity", "--config", str(world_cfg), "--connect", endpoint,
             "--observer-wait", "0"],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert fitness_only.returncode == 0, fitness_only.stderr[-2000:]
    finally:
        world.send_signal(2)
        world.wait(timeout=30)
