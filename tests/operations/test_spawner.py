"""Agents forked by the spawner (robot_agent/spawner.py) behave as started ones do: their
output in their log, their exit code, a signal's negative code, stopped by pid, dead with the
process that started them, and sharing the spawner's memory."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from operations.processes import Child, Spawner, stop_all

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[2]


def _wait(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _gone(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state == "Z"


@pytest.fixture
def spawner(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the spawner imports the tests' child from here
    s = Spawner(tmp_path / "spawner.log", startup_timeout_s=120)
    s.start()
    yield s
    for child in s.forked:  # what the test left running, by pid, then the spawner
        if child.poll() is None:
            os.kill(child.pid, signal.SIGINT)
    stop_all([s.child], grace_s=10)


def _child(spawner, tmp_path, name):
    flag = tmp_path / f"{name}.flag"
    child = Child(
        name,
        [sys.executable, "-m", "tests.operations.spawned", str(flag)],
        tmp_path / f"{name}.log",
        spawner=spawner,
    )
    child.start()
    _wait(lambda: flag.exists() and flag.read_text() == "up", 30, f"{name} to start")
    return child, flag


def test_a_forked_agent_exits_with_its_code_and_writes_its_log(spawner, tmp_path):
    bad = Child(
        "bad",
        [sys.executable, "-m", "robot_agent", "--run-id", "r", "--robot-id", "-1"],
        tmp_path / "bad.log",
        spawner=spawner,
    )
    bad.start()
    assert bad.proc.pid != spawner.child.proc.pid
    assert bad.proc.wait(timeout=30) == 2
    assert "--robot-id >= 0" in bad.log.read_text()
    assert not bad.alive


def test_forked_children_are_stopped_by_pid_like_the_others(spawner, tmp_path):
    one, one_flag = _child(spawner, tmp_path, "one")
    two, two_flag = _child(spawner, tmp_path, "two")
    assert "spawned: up" in one.log.read_text()
    os.kill(two.proc.pid, signal.SIGKILL)
    assert two.proc.wait(timeout=10) == -signal.SIGKILL
    stop_all([one, spawner.child], grace_s=30)
    assert one.proc.returncode == 0 and one_flag.read_text() == "ended by SIGINT"
    assert spawner.child.proc.returncode == 0  # it waited for its child, then ended
    assert two_flag.read_text() == "up"  # SIGKILL: no handler ran


def test_a_garbled_request_is_refused_and_the_spawner_serves_on(spawner, tmp_path):
    stdin = spawner.child.proc.stdin
    for garbage in (b"not json\n", b"[1, 2]\n", b'{"module": 3, "argv": [], "log": "x"}\n'):
        stdin.write(garbage)
        stdin.flush()
        assert "refused" in spawner._replies.get(timeout=10)
    child, _ = _child(spawner, tmp_path, "after")
    assert child.alive


def test_a_dead_spawner_takes_its_children_and_the_next_start_brings_it_back(spawner, tmp_path):
    orphan, flag = _child(spawner, tmp_path, "orphan")
    other, other_flag = _child(spawner, tmp_path, "other")
    first = spawner.child.proc.pid
    os.kill(first, signal.SIGKILL)
    # its children get SIGTERM (the parent-death signal) and are reported with that code
    assert orphan.proc.wait(timeout=20) == -signal.SIGTERM
    assert flag.read_text() == "ended by SIGTERM"
    again, _ = _child(spawner, tmp_path, "again")
    assert spawner.child.proc.pid != first and spawner.child.restarts == 1
    assert again.alive
    # a child of the dead spawner first looked at after the new one started is gone too
    assert other.proc.wait(timeout=20) == -signal.SIGTERM
    assert other_flag.read_text() == "ended by SIGTERM"


def test_a_forked_child_shares_what_the_spawner_loaded(spawner, tmp_path):
    _, flag = _child(spawner, tmp_path, "small")
    rollup = Path(f"/proc/{spawner.child.proc.pid}/smaps_rollup").read_text()
    rss_mb = next(int(x.split()[1]) for x in rollup.splitlines() if x.startswith("Rss:")) / 1024
    uss_mb = float(flag.with_suffix(".uss").read_text())
    # the spawner holds numpy, zenoh, numba and the agent's kernels (about 190 MB resident);
    # a child that wrote to little of it holds a small part of its own
    assert rss_mb > 100
    assert uss_mb < 0.25 * rss_mb, (uss_mb, rss_mb)
    # and it forks from one thread: numpy's BLAS, which starts one a core, was told not to
    assert len(os.listdir(f"/proc/{spawner.child.proc.pid}/task")) == 1


LAUNCHER = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    from operations.processes import Child, Spawner
    tmp = Path(sys.argv[1])
    s = Spawner(tmp / "spawner.log")
    s.start()
    c = Child("c", [sys.executable, "-m", "tests.operations.spawned", str(tmp / "c.flag")],
              tmp / "c.log", spawner=s)
    c.start()
    print(json.dumps([s.child.proc.pid, c.proc.pid]), flush=True)
    sys.stdin.read()
    """
)


def test_a_killed_launcher_leaves_neither_the_spawner_nor_its_children(tmp_path):
    launcher = subprocess.Popen(
        [sys.executable, "-c", LAUNCHER, str(tmp_path)],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        pids = json.loads(launcher.stdout.readline())
        flag = tmp_path / "c.flag"
        _wait(lambda: flag.exists() and flag.read_text() == "up", 30, "the child to start")
        launcher.kill()
        launcher.wait(timeout=10)
        _wait(lambda: all(_gone(p) for p in pids), 30, "the spawner and its child to go")
        assert flag.read_text() == "ended by SIGTERM"
    finally:
        if launcher.poll() is None:
            launcher.kill()
