"""Repeated agent crashes: a random agent killed every few seconds for a minute (16 agents)."""

import os
import random
import signal
import time

import pytest

from tests.integration.conftest import children, rows, wait_for

pytestmark = pytest.mark.integration


def test_agents_killed_every_few_seconds_for_a_minute_all_histories_gapless(launched):
    start, out = launched
    agents, evaluations = 16, 10
    proc = start(
        agents,
        "--evaluations",
        str(evaluations),
        "--steps",
        "1500",
        "--max-restarts",
        "100",
        "--startup-timeout",
        "300",
    )
    wait_for(lambda: len(rows(out)) >= 1, 300, "the first evaluations")
    rng = random.Random(7)
    kills = 0
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end and proc.poll() is None:
        pids = children(out)
        name = rng.choice([n for n in pids if n.startswith("agent-")])
        try:
            os.kill(pids[name], signal.SIGKILL)
            kills += 1
        except ProcessLookupError:
            pass  # already finished or being restarted
        time.sleep(3)
    assert proc.poll() is None, "the run should outlast the minute of kills"
    _, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stderr[-3000:]
    assert kills >= 10 and stderr.count("exited with -9; restart") >= 10
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(agents) for e in range(evaluations)]
