"""The soak benchmark's account of a swarm that did not come up."""

import sys
import types

import pytest

from benchmarks.swarm import _not_up
from operations.processes import Child, stop_all

pytestmark = pytest.mark.processes


def test_a_swarm_that_did_not_come_up_names_the_processes_that_exited_and_their_last_words(
    tmp_path,
):
    gone = Child("agent-3", [sys.executable, "-c", "print('kernels: boom'); exit(2)"],
                 tmp_path / "agent-3.log")  # fmt: skip
    alive = Child("agent-4", [sys.executable, "-c", "import time; time.sleep(60)"],
                  tmp_path / "agent-4.log")  # fmt: skip
    try:
        gone.start()
        alive.start()
        assert gone.proc.wait(timeout=60) == 2
        why = _not_up([gone, alive], types.SimpleNamespace(robot_ids=(0, 1, 2)), 128)
    finally:
        stop_all([alive, gone])
    lines = why.splitlines()
    assert lines[0] == "the soak swarm did not come up: 3 of 128 robots joined"
    assert lines[1:] == ["agent-3 exited (2): kernels: boom"]
