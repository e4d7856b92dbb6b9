"""The secured swarm against an attacker who holds one agent's credentials.

Every attacker and monitor session here is written with zenoh-python directly, from the
deployment's own json5 files, not with the project's node code. Each attack has a control:
the same attack against an access list weakened the way it used to be, which must succeed,
so that a pass means the access list (not luck or a bug in the attack) stopped it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from experiments.config import ExperimentConfig, to_toml
from operations.processes import Child, free_port, stop_all
from swarm_protocol import codec
from swarm_protocol.messages import Act, EvalReport, Sense
from tests.integration.conftest import ROOT, rows, wait_for

pytestmark = pytest.mark.integration
EVALUATIONS, STEPS = 3, 300
SECRET_NAMES = ("credentials.txt", "world.json5", "observer.json5", "monitor.json5")


def make_deployment(out: Path, agents: int = 3, *extra: str) -> Path:
    subprocess.run(
        [sys.executable, "-m", "experiments", "secure", str(agents), "--out", str(out),
         "--port", str(free_port()), "--test-certs", *extra],
        cwd=ROOT, check=True, capture_output=True, timeout=120,
    )  # fmt: skip
    return out


@pytest.fixture
def deployment(tmp_path):
    return make_deployment(tmp_path / "secure")


def weaken(deployment: Path, where: Path, *, rule: str, keys: list[str]) -> Path:
    """A copy of the deployment whose world lets `rule` cover `keys` (its old, loose form)."""
    shutil.copytree(deployment, where)
    world = where / "world.json5"
    data = json.loads(world.read_text())
    (target,) = [r for r in data["access_control"]["rules"] if r["id"] == rule]
    target["key_exprs"] = keys
    world.write_text(json.dumps(data))
    return where


def raw_session(config_file: Path, *, without_auth: bool = False) -> zenoh.Session:
    """A client session from a deployment's json5, optionally without its user/password."""
    data = json.loads(Path(config_file).read_text())
    if without_auth:
        del data["transport"]["auth"]
    return zenoh.open(zenoh.Config.from_json5(json.dumps(data)))


class Counter:
    def __init__(self) -> None:
        self.n = 0
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.n += 1


class Nodes:
    """World, observer and agents started one by one (the order is the test's), each from the
    deployment's own config file, stopped by pid at the end."""

    def __init__(self, tmp: Path, deployment: Path, *, grants: bool = True) -> None:
        self.tmp, self.deployment = tmp, deployment
        self.run_id = "secured"
        self.out = tmp / "run"
        self.out.mkdir(parents=True)
        cfg = ExperimentConfig().replace("run", evaluations=EVALUATIONS, steps=STEPS)
        # isolated: robot 0's run depends on nothing but its own agent's acts (and, in a shared
        # arena today, on the order the agents join: issue 18)
        cfg = cfg.replace("run", protocol="embodied").replace("world", mode="isolated")
        self.config = tmp / "config.toml"
        self.config.write_text(to_toml(cfg))
        self.grants = grants
        self.children: list[Child] = []

    def _start(self, name: str, module: str, user: str, *args: str) -> Child:
        child = Child(
            name,
            [sys.executable, "-m", module, "--run-id", self.run_id, "--config", str(self.config),
             "--zenoh-config", str(self.deployment / f"{user}.json5"), *args],
            self.out / "logs" / f"{name}.log",
        )  # fmt: skip
        child.start()
        self.children.append(child)
        return child

    def world(self) -> Child:
        grants = ["--grants", str(self.deployment / "agents.json")] if self.grants else []
        child = self._start("world", "world_server", "world", "--start-robots", "2", *grants)
        self._ready(child)
        return child

    def observer(self) -> Child:
        child = self._start(
            "observer", "observer", "observer", "--out", str(self.out), "--robots", "2",
            "--fitness", "curiosity",
        )  # fmt: skip
        self._ready(child)
        return child

    def _ready(self, child: Child) -> None:
        wait_for(lambda: b"READY" in child.log.read_bytes() or not child.alive, 60, child.name)
        assert child.alive, child.log.read_text()[-2000:]

    def agent(self, robot: int) -> Child:
        return self._start(
            f"agent-{robot}", "robot_agent", f"agent-{robot}", "--robot-id", str(robot),
            "--fitness", "curiosity", "--checkpoint-dir", str(self.out / "checkpoints"),
        )  # fmt: skip

    def log(self, name: str) -> str:
        return (self.out / "logs" / f"{name}.log").read_text()

    def stop(self) -> None:
        stop_all(self.children)


@pytest.fixture
def nodes(tmp_path):
    started = []

    def make(deployment: Path, *, grants: bool = True) -> Nodes:
        n = Nodes(tmp_path / f"n{len(started)}", deployment, grants=grants)
        started.append(n)
        return n

    yield make
    for n in started:
        n.stop()


# -- (a) authentication ------------------------------------------------------------------------
def test_tls_without_a_password_cannot_open_but_the_same_client_with_credentials_reads(
    deployment, nodes
):
    n = nodes(deployment)
    n.world()
    with pytest.raises(zenoh.ZError):  # trusts the CA (TLS would pass): the password is missing
        raw_session(deployment / "monitor.json5", without_auth=True)
    control = raw_session(deployment / "monitor.json5")
    try:
        got = Counter()
        control.declare_subscriber(f"swarm/{n.run_id}/world/status", got)
        wait_for(lambda: got.n >= 2, 20, "the monitor to receive the world's status")
    finally:
        control.close()


# -- (b) forged acts ---------------------------------------------------------------------------
class Forger:
    """agent-2's credentials put well-formed acts on robot 0's act key for as long as the run
    lasts: the tick of robot 0's latest sense and the evaluation and step that come next, both
    learnt from a monitor session, with commands of the attacker's choosing. With each, it
    poses as the world (a sense of the next tick to agent-0) and forges robot 0's report of
    the evaluation under way."""

    def __init__(self, deployment: Path, run_id: str) -> None:
        self.monitor = raw_session(deployment / "monitor.json5")
        self.attacker = raw_session(deployment / "agent-2.json5")
        root = f"swarm/{run_id}/agent/agent-0"
        self.key = f"{root}/act"
        self.sense_key = f"{root}/sense"
        self.eval_key = f"swarm/{run_id}/robot/0/eval"
        self.sent = 0
        self.others_sent = 0
        self.senses_received = Counter()
        # a session of its own: the attacker's own session would hand it its forged senses
        self.listener = raw_session(deployment / "agent-2.json5")
        self.listener.declare_subscriber(f"{root}/sense", self.senses_received)
        self._last = (0, -1)  # evaluation and step of robot 0's latest real act
        self.monitor.declare_subscriber(f"{root}/act", self._on_act)
        # every sense answered in the subscriber's callback, at once: the forger races
        # agent-0 as fast as the agent answers, however fast the swarm ticks (a thread that
        # polled a ring of senses fell behind a fast swarm and forged a third of its ticks)
        self.monitor.declare_subscriber(f"{root}/sense", self._forge)

    def _on_act(self, sample: zenoh.Sample) -> None:
        act = codec.decode(sample.payload.to_bytes(), "act", robot_ids=(0,))
        self._last = (int(act.evaluation[0]), int(act.step[0]))

    def _forge(self, sample: zenoh.Sample) -> None:
        tick = codec.decode(sample.payload.to_bytes(), "sense", robot_ids=(0,)).tick
        evaluation, step = self._last
        step += 1
        if step == STEPS:
            evaluation, step = evaluation + 1, 0
        forged = Act(tick, (0,), np.array([[-1.0, 20.0]]), np.array([evaluation]),
                     np.array([step]), np.zeros(1, bool))  # fmt: skip
        payload = codec.encode(forged)
        for _ in range(3):
            self.attacker.put(self.key, payload)
            self.sent += 1
        sense = Sense(tick + 1, (0,), np.zeros((1, 8)), np.zeros(1), np.zeros(1))
        self.attacker.put(self.sense_key, codec.encode(sense))
        report = EvalReport(0, evaluation, tick, 1e9, 0.0, 0.2, "accepted", False, 0, 1)
        self.attacker.put(self.eval_key, codec.encode(report))
        self.others_sent += 2

    def close(self) -> None:
        for session in (self.monitor, self.attacker, self.listener):  # the callbacks first
            session.close()


def _run_with_forger(n: Nodes, *, attack: bool) -> tuple[list[dict], Forger | None]:
    n.world()
    observer = n.observer()
    forger = Forger(n.deployment, n.run_id) if attack else None
    try:
        for robot in (0, 1):
            n.agent(robot)
        wait_for(lambda: observer.proc.poll() is not None, 240, "the run to end")
    finally:
        if forger is not None:
            forger.close()
        n.stop()  # the next run's world listens on the same port
    assert observer.proc.returncode == 0, n.log("observer")[-2000:]
    robot0 = [r for r in rows(n.out) if r["robot_id"] == "0"]
    return sorted(robot0, key=lambda r: int(r["evaluation"])), forger


def forger_run_dir(tmp_path: Path, n: int) -> Path:
    return tmp_path / f"n{n}" / "run"


def test_forged_acts_on_robot_0s_key_change_nothing(deployment, nodes, tmp_path):
    clean, _ = _run_with_forger(nodes(deployment), attack=False)
    attacked, forger = _run_with_forger(nodes(deployment), attack=True)
    assert forger.sent > 1000  # the attacker kept at it for the whole run
    assert forger.senses_received.n == 0  # and never saw one of robot 0's senses
    assert len(clean) == EVALUATIONS
    assert attacked == clean  # every column of robot 0's rows
    summary = json.loads((forger_run_dir(tmp_path, 1) / "summary.json").read_text())
    assert summary["drops"] == {"observer": {}, "world": {}}  # nothing forged got through
    print(
        f"forged acts sent: {forger.sent}, forged senses and reports: {forger.others_sent}, "
        f"senses received: {forger.senses_received.n}"
    )
    # control: an access list that lets agent-2 publish on agent-0's act key, as a loose rule
    # would, lets the same forger change robot 0's run
    loose = weaken(
        deployment,
        tmp_path / "loose-acts",
        rule="agent-2-publish",
        keys=["swarm/*/agent/*/act", "swarm/*/robot/2/eval", "swarm/*/robot/2/sms"],
    )
    forged, forger = _run_with_forger(nodes(loose), attack=True)
    assert forger.sent > 1000
    assert forged != clean


# -- (c) a token naming another agent's robot ----------------------------------------------------
class Claim:
    """The attacker's session and its token: dropping the token object undeclares it."""

    def __init__(self, session: zenoh.Session, token: object, senses: Counter) -> None:
        self.session, self.token, self.senses = session, token, senses

    def close(self) -> None:
        self.session.close()


def _claim_robot_0(n: Nodes) -> tuple[Claim, Counter]:
    """agent-2's credentials declare the token that says agent-2 hosts robot 0, before agent-0
    joins, and answer every sense the world sends them; returns the session and the senses
    it received. The put that follows the declaration on the same link, once the monitor has
    it, shows the router has handled the declaration."""
    attacker = raw_session(n.deployment / "agent-2.json5")
    monitor = raw_session(n.deployment / "monitor.json5")
    root = f"swarm/{n.run_id}"
    marker = Counter()
    monitor.declare_subscriber(f"{root}/robot/2/sms", marker)
    senses = Counter()
    act_pub = attacker.declare_publisher(f"{root}/agent/agent-2/act")

    def answer(sample: zenoh.Sample) -> None:
        senses(sample)
        tick = codec.decode(sample.payload.to_bytes(), "sense", robot_ids=(0,)).tick
        act_pub.put(codec.encode(Act(tick, (0,), np.array([[1.0, 20.0]]), np.zeros(1, np.int64),
                                     np.zeros(1, np.int64), np.zeros(1, bool))))  # fmt: skip

    attacker.declare_subscriber(f"{root}/agent/agent-2/sense", answer)
    attacker.declare_subscriber(f"{root}/agent/agent-0/sense", senses)
    token = attacker.liveliness().declare_token(f"{root}/alive/agent/agent-2/0")
    deadline = time.monotonic() + 20
    while marker.n == 0 and time.monotonic() < deadline:
        attacker.put(f"{root}/robot/2/sms", b"marker")
        time.sleep(0.05)
    monitor.close()
    assert marker.n > 0, "the attacker's link never reached the router"
    return Claim(attacker, token, senses), senses


def test_a_token_naming_robot_0_is_refused_and_agent_0_drives_it(deployment, nodes, tmp_path):
    n = nodes(deployment)
    n.world()
    observer = n.observer()
    attacker, senses = _claim_robot_0(n)
    try:
        for robot in (0, 1):
            n.agent(robot)
        wait_for(lambda: observer.proc.poll() is not None, 240, "the run to end")
    finally:
        attacker.close()
        n.stop()
    assert observer.proc.returncode == 0, n.log("observer")[-2000:]
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(n.out))
    assert got == [(r, e) for r in (0, 1) for e in range(EVALUATIONS)]
    world = n.log("world")
    assert "agent agent-0 joined with robots [0]" in world  # robot 0 driven by agent-0 alone
    assert "agent-2" not in world  # refused by the router: the world never saw it
    assert senses.n == 0
    print(f"senses received by the attacker: {senses.n}")

    # control 1: the old rule (any token under agent-2's name) lets the token through the
    # router; the world's own check of the grants still drops it
    loose = weaken(
        deployment, tmp_path / "loose-token", rule="agent-2-token",
        keys=["swarm/*/alive/agent/agent-2/**"],
    )  # fmt: skip
    n = nodes(loose)
    n.world()
    observer = n.observer()
    attacker, senses = _claim_robot_0(n)
    try:
        wait_for(lambda: "robot-not-granted" in n.log("world"), 20, "the world's drop")
        time.sleep(1)  # the token stays declared: the world never lets it join
        for robot in (0, 1):
            n.agent(robot)
        wait_for(lambda: observer.proc.poll() is not None, 240, "the run to end")
    finally:
        attacker.close()
        n.stop()
    assert observer.proc.returncode == 0
    assert "agent agent-2 joined" not in n.log("world") and senses.n == 0
    assert "agent agent-0 joined with robots [0]" in n.log("world")

    # control 2: the same loose rule and a world without grants: robot 0 is taken over
    n = nodes(loose, grants=False)
    n.world()
    n.observer()
    attacker, senses = _claim_robot_0(n)
    try:
        wait_for(lambda: "agent agent-2 joined with robots [0]" in n.log("world"), 20, "takeover")
        for robot in (0, 1):
            n.agent(robot)
        wait_for(lambda: senses.n >= 50, 60, "the attacker to receive robot 0's senses")
        wait_for(lambda: "robot-taken" in n.log("world"), 20, "agent-0 to be refused")
    finally:
        attacker.close()


# -- (d) who can read the secrets ----------------------------------------------------------------
def _secret_files(deployment: Path) -> list[Path]:
    found = [deployment / name for name in SECRET_NAMES]
    found += sorted(deployment.glob("agent-*.json5")) + sorted(deployment.glob("certs/*.key"))
    return found


def test_every_secret_file_is_private_and_the_launcher_refuses_a_readable_one(tmp_path):
    deployment = make_deployment(tmp_path / "secure", 2, "--robots-per-agent", "2")
    secrets = _secret_files(deployment)
    assert len(secrets) == 4 + 2 + 2  # four users' files, two agents, two private keys
    for path in secrets:
        assert (path.stat().st_mode & 0o777) == 0o600, path
    grants = json.loads((deployment / "agents.json").read_text())
    assert grants["agents"] == {"agent-0": [0, 1], "agent-2": [2, 3]}
    world = json.loads((deployment / "world.json5").read_text())
    tokens = {
        r["id"]: r["key_exprs"] for r in world["access_control"]["rules"] if "token" in r["id"]
    }
    assert tokens["agent-0-token"] == ["swarm/*/alive/agent/agent-0/0,1"]
    for path in secrets:
        path.chmod(0o640)
        proc = subprocess.run(
            [sys.executable, "-m", "experiments", "swarm", "2", "--robots-per-agent", "2",
             "--secure", str(deployment), "--out", str(tmp_path / "never")],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert str(path.resolve()) in proc.stderr and "chmod 600" in proc.stderr
        assert not (tmp_path / "never").exists()  # refused before anything started
        path.chmod(0o600)


@pytest.mark.root
@pytest.mark.skipif(
    os.geteuid() != 0 or not shutil.which("runuser"), reason="needs root to act as user nobody"
)
def test_another_local_user_cannot_read_the_credentials_unless_the_mode_allows_it():
    # a world-traversable directory, so that only the files' own modes stand in the way
    top = Path(tempfile.mkdtemp(prefix="secure-modes-"))
    try:
        top.chmod(0o755)
        deployment = make_deployment(top / "secure", 1)
        (deployment / "certs").chmod(0o755)  # as above: only the files' modes matter

        def nobody_reads(path: Path) -> bool:
            cmd = ["runuser", "-u", "nobody", "--", "cat", str(path)]
            return subprocess.run(cmd, capture_output=True, timeout=30).returncode == 0

        secrets = _secret_files(deployment)
        assert not any(nobody_reads(p) for p in secrets)
        assert nobody_reads(deployment / "agents.json")  # control: nobody can read at all
        secrets[0].chmod(0o644)  # control: the mode it used to have
        assert nobody_reads(secrets[0])
    finally:
        shutil.rmtree(top)


def test_the_launcher_runs_a_secured_swarm_of_two_robots_per_agent(tmp_path, launched):
    deployment = make_deployment(tmp_path / "secure", 2, "--robots-per-agent", "2")
    start, out = launched
    proc = start(2, "--robots-per-agent", "2", "--evaluations", "2", "--steps", "200",
                 "--secure", str(deployment))  # fmt: skip
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(4) for e in range(2)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["drops"]["world"] == {} and summary["drops"]["observer"] == {}
    # a deployment made for one robot per agent does not fit this swarm, and says why
    one = make_deployment(tmp_path / "one", 4)
    proc = subprocess.run(
        [sys.executable, "-m", "experiments", "swarm", "2", "--robots-per-agent", "2",
         "--secure", str(one), "--out", str(tmp_path / "never")],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2 and "--robots-per-agent 2" in proc.stderr


def test_the_world_and_agents_roles_run_a_secured_swarm_split_over_two_launchers(tmp_path):
    """Each host's launcher with --secure: the world role with the router's files, the agents
    role with the agents' (no --connect: the endpoint is in their files)."""
    deployment = make_deployment(tmp_path / "secure", 2)
    world_out, agents_out = tmp_path / "world", tmp_path / "agents"
    swarm = [sys.executable, "-m", "experiments", "swarm"]
    world = subprocess.Popen(
        [*swarm, "2", "--role", "world", "--secure", str(deployment), "--out", str(world_out),
         "--run-id", "split", "--evaluations", "2", "--steps", "150"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        agents = subprocess.run(
            [*swarm, "--role", "agents", "--secure", str(deployment), "--run-id", "split",
             "--robot-ids", "0-1", "--out", str(agents_out)],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert agents.returncode == 0, agents.stderr[-3000:]
        _, err = world.communicate(timeout=120)
        assert world.returncode == 0 and "run complete" in err, err[-3000:]
    finally:
        if world.poll() is None:
            world.send_signal(signal.SIGINT)
            world.wait(timeout=60)
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(world_out))
    assert got == [(r, e) for r in range(2) for e in range(2)]
    assert "the world's config" in (agents_out / "logs" / "agent-0.log").read_text()
