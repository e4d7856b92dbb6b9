"""The swarm benchmarks' account of a swarm that did not come up."""

import sys
import time
import types

import pytest

from benchmarks.swarm import _measure, _not_up
from operations.processes import Child, free_port, stop_all
from swarm_protocol import node as znode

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
        why = _not_up(
            [gone, alive], types.SimpleNamespace(robot_ids=(0, 1, 2)), 128, what="the soak swarm"
        )
    finally:
        stop_all([alive, gone])
    lines = why.splitlines()
    assert lines[0] == "the soak swarm did not come up: 3 of 128 robots joined"
    assert lines[1:] == ["agent-3 exited (2): kernels: boom"]


def _sleeper(tmp_path, name: str, said: str) -> Child:
    code = f"print({said!r}, flush=True); import time; time.sleep(60)"
    return Child(name, [sys.executable, "-c", code], tmp_path / f"{name}.log")


def test_when_every_process_is_alive_the_first_agents_that_did_not_join_are_named(tmp_path):
    agents = [_sleeper(tmp_path, f"agent-{i}", f"agent {i} waiting") for i in range(6)]
    try:
        for a in agents:
            a.start()
        for a in agents:  # each has said its line
            for _ in range(200):
                if a.log.exists() and a.log.read_text().strip():
                    break
                time.sleep(0.05)
        # 2 robots an agent: agents 0 and 2 are in, agent 1 half in, 3, 4, 5 out
        status = types.SimpleNamespace(robot_ids=(0, 1, 2, 4, 5))
        why = _not_up(agents, status, 12, per_agent=2, show=2).splitlines()
        nothing = _not_up(agents, None, 12, per_agent=2).splitlines()
    finally:
        stop_all(agents)
    assert why == [
        "the swarm did not come up: 5 of 12 robots joined",
        "agent-1 has not joined: agent 1 waiting",
        "agent-3 has not joined: agent 3 waiting",
    ]
    assert nothing == ["the swarm did not come up: no status from the world"]


def test_measuring_a_swarm_whose_world_never_reports_fails_naming_the_exited_processes(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = znode.open_session(znode.SessionOptions("router", listen=(endpoint,)))
    gone = Child("world", [sys.executable, "-c", "print('no arena'); exit(2)"],
                 tmp_path / "world.log")  # fmt: skip
    try:
        gone.start()
        assert gone.proc.wait(timeout=60) == 2
        t0 = time.monotonic()
        with pytest.raises(RuntimeError) as err:
            _measure(endpoint, 4, 1.0, 1.5, procs=[gone])
        assert time.monotonic() - t0 < 30
    finally:
        router.close()
    assert str(err.value).splitlines() == [
        "the swarm did not come up: no status from the world",
        "world exited (2): no arena",
    ]
