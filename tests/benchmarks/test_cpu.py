"""`benchmarks.cpu`: each thread's CPU a tick, and a World's step beside other work."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from benchmarks.cpu import per_tick, shell_costs, step_costs, swarm_cpu, thread_cpu


def test_a_busy_thread_is_counted_by_its_name_and_the_main_thread_as_main():
    """A thread that spins for 0.3 s (and stays alive, so /proc still lists it) shows about
    0.3 s of CPU; the main thread, asleep meanwhile, is named ``main``; threads that used
    nothing are left out."""
    pid = os.getpid()
    done = threading.Event()

    def spin_then_wait():
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            pass
        done.wait()

    before = thread_cpu(pid)
    burner = threading.Thread(target=spin_then_wait)
    burner.start()
    time.sleep(0.5)
    after = thread_cpu(pid)
    done.set()
    burner.join()
    got = per_tick(before, after, ticks=1.0, main_tid=pid)
    assert got.get("main", 0.0) < 0.1e6
    others = [v for k, v in got.items() if k != "main"]
    assert others and 0.2e6 <= max(others) <= 0.45e6
    assert per_tick(after, after, ticks=1.0, main_tid=pid) == {}


def test_a_steps_cost_is_measured_for_each_kind_and_bad_commands_are_refused():
    # in a process of its own, as the command runs it: in this one, four Worlds may fit in
    # memory that earlier tests freed, and add nothing to its resident size
    code = (
        "import json; from benchmarks.cpu import step_costs; "
        "print(json.dumps(step_costs(junk_mb=1, blocks=2, steps=10)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    costs = json.loads(out.stdout.splitlines()[-1])
    assert costs.pop("shapes") > 64 and costs.pop("world_mb") > 0  # 64 discs and walls
    assert set(costs) == {"alone", "two_worlds", "1_mb_between"}
    for figures in costs.values():
        assert len(figures["blocks_us"]) == 2
        assert 0.0 < figures["median_us"] < 1e5
        assert figures["median_us"] == float(np.median(figures["blocks_us"]))
    with pytest.raises(ValueError, match="commands"):
        step_costs(blocks=1, steps=1, commands="random")


def test_the_world_shell_answers_every_act_with_a_sense_and_pools_small_agents():
    """Every agent gets its first sense and then one a tick, and agents of fewer than
    OWN_SHARD_ROBOTS robots share a shard while bigger ones get their own, as in the world
    server: the figures are of the real commands."""
    small = shell_costs(3, 1, ticks=10, warmup=5)
    assert small["senses"] == 3 * (1 + 5 + 10) and small["shards"] == 1
    big = shell_costs(2, 32, ticks=10, warmup=5)
    assert big["senses"] == 2 * (1 + 5 + 10) and big["shards"] == 2
    for r in (small, big):
        assert r["steps_us"] > 0.0 and r["shell_us"] > 0.0  # no timing compared: a test
        assert r["per_agent_us"] == pytest.approx((r["shell_us"] - r["steps_us"]) / r["agents"])


@pytest.mark.integration
def test_a_null_swarms_processes_are_measured_thread_by_thread_and_stopped():
    """Two null agents of one robot: ticks come, the world's main thread and each agent
    spent CPU in them, and no process is left once it returns."""
    r = swarm_cpu(2, 1, null=True, seconds=1.5)
    assert r["ticks_per_s"] > 10 and r["robot_steps_per_s"] == 2 * r["ticks_per_s"]
    assert r["world_threads_us"]["main"] > 0
    assert len(r["agents_us"]) == 2 and min(r["agents_us"]) > 0
    assert r["world_us"] == pytest.approx(sum(r["world_threads_us"].values()))
    assert len(r["pids"]) == 3
    assert r["world_main_wait_us"] >= 0 and len(r["agents_main_wait_us"]) == 2
    assert min(r["agents_main_wait_us"]) >= 0
    assert not [pid for pid in r["pids"] if os.path.exists(f"/proc/{pid}")]
