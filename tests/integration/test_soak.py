"""Repeated agent crashes: a random agent killed every few seconds for a minute (16 agents)."""

import os
import random
import signal
import time

import pytest

from tests.integration.conftest import children, gapless_histories, rows, stop_with_ctrl_c, wait_for

pytestmark = pytest.mark.integration


def test_agents_killed_every_few_seconds_for_a_minute_all_histories_gapless(launched):
    """The run is stopped with Ctrl-C after the minute of kills, rather than left to finish a
    fixed length: one long enough to outlast the minute on a fast machine took minutes more on
    a slow one. Every robot's history must then be gapless: evaluations 0, 1, ... with none
    missing or twice, each one complete (a killed agent's lost evaluation redone)."""
    start, out = launched
    agents = 16
    proc = start(
        agents,
        "--evaluations",
        "100000",
        "--steps",
        "500",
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
    wait_for(lambda: len(rows(out)) >= agents * 4, 120, "four evaluations a robot")
    stderr = stop_with_ctrl_c(proc)
    assert kills >= 10 and stderr.count("exited with -9; restart") >= 10
    gapless_histories(out, agents, at_least=2)
