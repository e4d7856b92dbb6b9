"""A network partition between hosts: world and agents in separate network namespaces."""

import subprocess
import sys
import time
import uuid

import pytest

from operations.processes import Child, stop_all
from tests.integration.conftest import ROOT, rows, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.root]  # network namespaces


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


@pytest.fixture
def two_hosts():
    """Namespaces `a` (10.211.x.1) and `b` (10.211.x.2) joined by a veth pair."""
    tag = uuid.uuid4().hex[:6]
    a, b = f"csw-a-{tag}", f"csw-b-{tag}"
    subnet = 200 + int(tag[:2], 16) % 50
    try:
        _ip("netns", "add", a)
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        pytest.skip(
            f"network namespaces cannot be created here ({exc}); the partition test "
            f"needs root and iproute2"
        )
    try:
        _ip("netns", "add", b)
        _ip("link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}")
        _ip("link", "set", f"va{tag}", "netns", a)
        _ip("link", "set", f"vb{tag}", "netns", b)
        for ns, dev, addr in ((a, f"va{tag}", 1), (b, f"vb{tag}", 2)):
            _ip("-n", ns, "addr", "add", f"10.211.{subnet}.{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield {"a": a, "b": b, "world_ip": f"10.211.{subnet}.1", "link": (b, f"vb{tag}")}
    finally:
        for ns in (a, b):
            _ip("netns", "del", ns, check=False)


def test_agents_rejoin_after_a_five_second_partition_without_restarting(tmp_path, two_hosts):
    out = tmp_path / "run"
    out.mkdir()
    endpoint = f"tcp/{two_hosts['world_ip']}:7447"
    config = out / "config.toml"
    config.write_text(
        '[run]\nevaluations = 6\nsteps = 1000\nprotocol = "embodied"\n[world]\nmode = "shared"\n'
    )
    py = sys.executable
    common = ["--run-id", "part", "--config", str(config)]
    procs: dict[str, Child] = {}

    def spawn(name, ns, args):
        child = Child(name, ["ip", "netns", "exec", ns, py, *args], out / f"{name}.log")
        child.start()
        procs[name] = child

    try:
        # both robots from the first tick: an agent that ran alone could finish before the cut
        spawn("world", two_hosts["a"], ["-m", "world_server", *common, "--listen", endpoint,
              "--start-robots", "2"])  # fmt: skip
        wait_for(lambda: b"READY" in (out / "world.log").read_bytes(), 60, "the world")
        spawn("observer", two_hosts["a"], ["-m", "observer", *common, "--out", str(out),
              "--robots", "2", "--fitness", "curiosity", "--connect", endpoint])  # fmt: skip
        for i in range(2):
            spawn(f"agent-{i}", two_hosts["b"], ["-m", "robot_agent", *common, "--robot-id",
                  str(i), "--fitness", "curiosity", "--checkpoint-dir", str(out / "ckpt"),
                  "--connect", endpoint])  # fmt: skip
        wait_for(lambda: len(rows(out)) >= 2, 180, "evaluations before the cut")
        pids = {n: c.proc.pid for n, c in procs.items()}
        ns, dev = two_hosts["link"]
        _ip("-n", ns, "link", "set", dev, "down")  # the partition
        time.sleep(5)  # the length of the cut, not a wait for something to happen
        _ip("-n", ns, "link", "set", dev, "up")
        procs["observer"].proc.wait(timeout=300)  # it leaves when every evaluation is written
        assert procs["observer"].proc.returncode == 0
        for i in range(2):
            assert procs[f"agent-{i}"].proc.wait(timeout=60) == 0
        assert {n: c.proc.pid for n, c in procs.items()} == pids  # nothing was restarted
        got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
        assert got == [(r, e) for r in range(2) for e in range(6)]
        world_log = (out / "world.log").read_text()
        assert "left" in world_log and world_log.count("joined") >= 4  # they came back
    finally:
        stop_all(list(procs.values()))


def test_two_hosts_as_the_readme_says_agents_first_then_a_five_second_cut(tmp_path, two_hosts):
    """README "Several hosts", literally: deploy/launch_swarm.sh --role agents on host b
    (started first: it waits for the world), --role world on host a; a 5 s cut mid-run."""
    launch = str(ROOT / "deploy" / "launch_swarm.sh")
    endpoint = f"tcp/{two_hosts['world_ip']}:7447"
    world_out, agents_out = tmp_path / "two-hosts", tmp_path / "agents"
    agents = Child(
        "agents",
        ["ip", "netns", "exec", two_hosts["b"], launch, "--role", "agents", "--connect",
         endpoint, "--run-id", "two-hosts", "--robot-ids", "0-1", "--out", str(agents_out)],
        tmp_path / "agents.log",
    )  # fmt: skip
    world = Child(
        "world",
        ["ip", "netns", "exec", two_hosts["a"], launch, "2", "--role", "world", "--listen",
         endpoint, "--out", str(world_out), "--evaluations", "4", "--steps", "500"],
        tmp_path / "world.log",
    )  # fmt: skip
    try:
        agents.start()
        agent_log = agents_out / "logs" / "agent-0.log"
        wait_for(
            lambda: agent_log.exists() and b"no router reachable" in agent_log.read_bytes(),
            120,
            "an agent trying to reach the world that is not there yet",
        )
        assert endpoint in agent_log.read_text()
        world.start()
        wait_for(lambda: len(rows(world_out)) >= 2, 240, "evaluations before the cut")
        ns, dev = two_hosts["link"]
        _ip("-n", ns, "link", "set", dev, "down")
        time.sleep(5)  # the length of the cut, not a wait for something to happen
        _ip("-n", ns, "link", "set", dev, "up")
        assert world.proc.wait(timeout=300) == 0, world.log.read_text()[-3000:]
        assert agents.proc.wait(timeout=180) == 0, agents.log.read_text()[-3000:]
        got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(world_out))
        assert got == [(r, e) for r in range(2) for e in range(4)]  # each written once
        assert "run complete" in world.log.read_text()
        assert "agents complete" in agents.log.read_text()
        assert "the world's config" in agent_log.read_text()  # it needed no config file
    finally:
        stop_all([agents, world])
