"""Helpers for tests that start real processes on loopback (multicast scouting off)."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """numba's disk cache filled once, as the launcher does, before any test starts a robot
    process: on a fresh clone every process would otherwise compile for ~10 s, and a test
    timing a process's start would time the compiler."""
    subprocess.run(
        [sys.executable, "-m", "experiments", "compile"], cwd=ROOT, check=True, timeout=600
    )


def swarm_cmd(out, agents, *args):
    return [sys.executable, "-m", "experiments", "swarm", str(agents), "--out", str(out), *args]


def end_processes(out: Path, launcher: subprocess.Popen | None) -> None:
    """End what this test started: the launcher, then (by pid) the children it recorded."""
    if launcher is not None and launcher.poll() is None:
        launcher.send_signal(signal.SIGINT)
        try:
            launcher.wait(timeout=30)
        except subprocess.TimeoutExpired:
            launcher.kill()
            launcher.wait(timeout=10)
    pids = out / "pids.json"
    if pids.exists():
        for pid in children(out).values():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)


def children(out: Path) -> dict[str, int]:
    """The launcher's children, name -> pid, from the run directory's pids.json."""
    return json.loads((out / "pids.json").read_text())["children"]


def wait_for(predicate, timeout_s: float, what: str, interval: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def wait_started(out: Path, processes: int, timeout_s: float = 60) -> None:
    """Wait until the launcher has recorded `processes` children (world, observer, agents;
    not the spawner that forks the agents)."""
    wait_for(
        lambda: (
            (out / "pids.json").exists()
            and len([name for name in children(out) if name != "spawner"]) == processes
        ),
        timeout_s,
        "all processes",
    )


def rows(out: Path) -> list[dict]:
    """Every row written so far, from each robot's run directory (<arena>/<fitness>/run-<NN>),
    with its ``robot_id``."""
    import csv

    found = []
    for path in sorted(out.glob("*/*/run-*/evaluations.csv")):
        robot = str(int(path.parent.name.split("-")[1]))
        with open(path, newline="") as fh:
            found += [{"robot_id": robot, **r} for r in csv.DictReader(fh) if r.get("tick")]
    return found


def stop_with_ctrl_c(proc: subprocess.Popen, timeout_s: float = 120) -> str:
    """Stop a launched run as a user does (Ctrl-C); returns its stderr. Such a run is left
    incomplete (exit 1), its files intact for a rerun to resume."""
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 1 and "run INCOMPLETE" in stderr, stderr[-3000:]
    return stderr


def gapless_histories(out: Path, robots: int, at_least: int) -> None:
    """Check each robot's evaluations in the run directory gapless: 0, 1, ... n - 1, none
    missing or written twice, and n at least `at_least`."""
    history: dict[int, list[int]] = {r: [] for r in range(robots)}
    for r in rows(out):
        history[int(r["robot_id"])].append(int(r["evaluation"]))
    for robot, evaluations in history.items():
        assert len(evaluations) >= at_least, (robot, evaluations)
        assert sorted(evaluations) == list(range(len(evaluations))), (robot, evaluations)


def checkpoint(out: Path, robot: int) -> tuple[int, bytes | None]:
    """Robot `robot`'s newest checkpoint in a run directory: (evaluations done, state)."""
    from swarm_protocol.files import Checkpoints

    for directory in out.glob(f"*/*/run-{robot:02d}"):
        try:
            return Checkpoints(directory).read()
        except (OSError, ValueError):  # mid-replacement: try again later
            return 0, None
    return 0, None


@pytest.fixture
def launched(tmp_path):
    """Start a swarm in the background; yields (start(agents, *args) -> Popen, out dir)."""
    out = tmp_path / "swarm"
    started = []

    def start(agents, *args):
        proc = subprocess.Popen(
            swarm_cmd(out, agents, *args),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        started.append(proc)
        return proc

    yield start, out
    for proc in started:
        end_processes(out, proc)
