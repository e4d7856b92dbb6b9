"""One model behind two shells: a lockstep swarm of real processes equals the in-process
runner with the same seed, file for file.

Each swarm's robots write the run directories replicate writes (``<arena>/<fitness>/run-NN``),
so robot k's ``evaluations.csv`` and visits are compared with run k's, every column and every
byte; only the kill -9 test leaves out ``tick``, the world's clock (the restarted robot's
evaluations end later on it, by the time its agent was away).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.conftest import (
    ROOT,
    checkpoint,
    children,
    end_processes,
    swarm_cmd,
    wait_for,
)

pytestmark = pytest.mark.integration
ARENA = "hard"


def _swarm(out: Path, agents: int, *args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        swarm_cmd(out, agents, "--act-timeout", "60", *args),
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    end_processes(out, None)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _replicate(out: Path, fitness: str, runs: int, budget: list[str], *extra: str) -> None:
    subprocess.run(
        [sys.executable, "-m", "experiments", "replicate", "--out", str(out), "--runs",
         str(runs), "--arenas", ARENA, "--fitnesses", fitness, "--workers", "1", *budget,
         *extra],
        cwd=ROOT, check=True, capture_output=True, timeout=600,
    )  # fmt: skip


def _run_files(root: Path, fitness: str, run: int) -> dict[str, bytes]:
    directory = root / ARENA / fitness / f"run-{run:02d}"
    return {
        n: (directory / n).read_bytes() for n in ("evaluations.csv", "visits.bin", "visits.idx")
    }


def _assert_same(swarm: Path, rep: Path, fitness: str, robots: int, evaluations: int) -> None:
    for k in range(robots):
        got, want = _run_files(swarm, fitness, k), _run_files(rep, fitness, k)
        assert got["evaluations.csv"].count(b"\n") == evaluations + 1  # header and every row
        for name in want:
            assert got[name] == want[name], f"robot {k}: {name} differs from run {k}'s"


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "model.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("protocol", ["paper", "embodied"])
@pytest.mark.parametrize(("agents", "per_agent"), [(2, 1), (1, 3)])
def test_an_isolated_swarm_equals_replicate(tmp_path, protocol, agents, per_agent):
    budget = ["--evaluations", "4", "--steps", "200", "--seed", "3"]
    swarm = tmp_path / "swarm"
    _swarm(swarm, agents, "--robots-per-agent", str(per_agent), "--mode", "isolated",
           "--protocol", protocol, "--fitness", "curiosity", *budget)  # fmt: skip
    rep = tmp_path / "rep"
    _replicate(rep, "curiosity", agents * per_agent, budget, "--protocol", protocol)
    _assert_same(swarm, rep, "curiosity", agents * per_agent, 4)


def test_a_shared_arena_swarm_equals_a_shared_in_process_run(tmp_path):
    """Robots that sense and touch each other: 3 agents joining in whatever order against
    runs 0-2 of one in-process batch in one shared arena."""
    budget = ["--evaluations", "3", "--steps", "300", "--seed", "1"]
    model = _config(tmp_path, '[world]\nmode = "shared"\n[run]\nprotocol = "embodied"\n')
    swarm = tmp_path / "swarm"
    _swarm(swarm, 3, "--fitness", "displacement", "--config", str(model), *budget)
    rep = tmp_path / "rep"
    _replicate(rep, "displacement", 3, budget, "--config", str(model))
    _assert_same(swarm, rep, "displacement", 3, 3)


@pytest.mark.parametrize("inherit", ["lineage", "robot"])
def test_a_discovery_swarm_equals_replicate(tmp_path, inherit):
    budget = ["--evaluations", "5", "--steps", "150", "--seed", "7"]
    model = _config(tmp_path, f'[fitness.discovery]\ninherit = "{inherit}"\n')
    swarm = tmp_path / "swarm"
    _swarm(swarm, 2, "--mode", "isolated", "--protocol", "paper", "--fitness", "discovery",
           "--config", str(model), *budget)  # fmt: skip
    rep = tmp_path / "rep"
    _replicate(rep, "discovery", 2, budget, "--config", str(model), "--protocol", "paper")
    _assert_same(swarm, rep, "discovery", 2, 5)


def test_an_embodied_agent_killed_and_restarted_resumes_where_its_robots_stood(tmp_path):
    """kill -9 after robot 1's third checkpoint: the restarted agent puts its robot back where
    its last completed evaluation ended, and every row but the world's clock is the
    uninterrupted run's."""
    evaluations, steps = 8, 300
    budget = ["--evaluations", str(evaluations), "--steps", str(steps), "--seed", "2"]
    swarm = tmp_path / "swarm"
    proc = subprocess.Popen(
        swarm_cmd(swarm, 2, "--mode", "isolated", "--protocol", "embodied", "--fitness",
                  "curiosity", *budget),
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_for(lambda: checkpoint(swarm, 1)[0] >= 3, 180, "robot 1's third checkpoint")
        os.kill(children(swarm)["agent-1"], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=600)
    finally:
        end_processes(swarm, proc)
    assert proc.returncode == 0, stderr[-3000:]
    assert "agent-1 exited with -9; restart 1" in stderr
    log = (swarm / "logs/agent-1.log").read_text()
    assert "robot 1 resumes at evaluation" in log
    assert "asking the world to put robots [1] back where their evaluations start" in log
    rep = tmp_path / "rep"
    _replicate(rep, "curiosity", 2, budget, "--protocol", "embodied")
    _assert_same(swarm, rep, "curiosity", 1, evaluations)  # robot 0: untouched, every byte
    got, want = _run_files(swarm, "curiosity", 1), _run_files(rep, "curiosity", 1)
    assert got["visits.bin"] == want["visits.bin"] and got["visits.idx"] == want["visits.idx"]
    got_rows = [r.split(",") for r in got["evaluations.csv"].decode().splitlines()]
    want_rows = [r.split(",") for r in want["evaluations.csv"].decode().splitlines()]
    assert want_rows[0][-1] == "tick" and len(got_rows) == evaluations + 1
    assert [r[:-1] for r in got_rows] == [r[:-1] for r in want_rows]  # all but the clock
