"""An experiment of many runs in one process keeps four files open per run
(`observer.results.RunTable`): on a machine whose processes start at the common soft limit of
1,024 open files, 300 runs failed mid-set-up with "Too many open files". `run_arena` now
raises the soft limit within the hard one, and says so clearly where the hard one is too low.

Each case runs in a child process, whose limits it sets itself: the test process's own are
left alone (a lowered hard limit cannot be raised again)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

resource = pytest.importorskip("resource")

_CHILD = """
import resource, sys
from pathlib import Path
from experiments.config import ExperimentConfig
from experiments.runner import Job, run_arena
from swarm_protocol.errors import SwarmError

soft, hard = int(sys.argv[1]), int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
root = Path(sys.argv[3])
cfg = ExperimentConfig().replace("run", evaluations=1, steps=3)
try:
    run_arena([Job("medium", "displacement", k) for k in range(300)], cfg, root)
except SwarmError as exc:
    print("SwarmError:", exc)
    sys.exit(7)
print("limit now", resource.getrlimit(resource.RLIMIT_NOFILE)[0])
"""


def _run(tmp_path: Path, soft: int, hard: int) -> subprocess.CompletedProcess:
    root = Path(__file__).resolve().parents[2]
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_CHILD), str(soft), str(hard), str(tmp_path)],
        cwd=root, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def _hard_limit() -> int:
    hard = resource.getrlimit(resource.RLIMIT_NOFILE)[1]
    return 1 << 20 if hard == resource.RLIM_INFINITY else hard


@pytest.mark.skipif(_hard_limit() < 1600, reason="this machine's hard limit is below 1,600")
def test_300_runs_start_under_a_soft_limit_of_1024_files(tmp_path):
    done = _run(tmp_path, 1024, _hard_limit())
    assert done.returncode == 0, done.stderr[-2000:]
    assert int(done.stdout.split("limit now")[1]) >= 300 * 4
    rows = list(tmp_path.glob("medium/displacement/run-*/evaluations.csv"))
    assert len(rows) == 300
    assert all(len(p.read_text().splitlines()) == 2 for p in rows)  # header and one row


def test_a_hard_limit_too_low_is_a_clear_error_before_any_run_starts(tmp_path):
    done = _run(tmp_path, 512, 1000)
    assert done.returncode == 7, (done.stdout, done.stderr[-2000:])
    said = done.stdout
    assert "300 runs" in said and "at most 1000" in said and "ulimit -Hn" in said
    assert not list(tmp_path.rglob("evaluations.csv"))  # nothing was started


def test_an_observer_of_more_robots_than_its_hard_limit_allows_says_so_and_starts_nothing(
    tmp_path,
):
    """The observer keeps four files open per robot: with a hard limit of 1,000 files, one of
    5,000 robots stops at once with a clear message (exit 2), before it connects to anything
    or makes its run directory."""
    out = tmp_path / "out"
    child = f"""
import resource, sys
resource.setrlimit(resource.RLIMIT_NOFILE, (512, 1000))
from observer.node import main
sys.exit(main(["--run-id", "r", "--out", {str(out)!r}, "--robots", "5000",
               "--connect", "tcp/127.0.0.1:9"]))
"""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run(
        [sys.executable, "-c", child], cwd=root, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2, (done.stdout, done.stderr[-2000:])
    assert "5000 robots" in done.stderr and "at most 1000" in done.stderr
    assert not out.exists()
