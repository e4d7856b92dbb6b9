"""The networked swarm with real processes: a launch, its recording, equivalence with the
in-process runner, an agent killed with -9, garbage on every key."""

import contextlib
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from tests.integration.conftest import (
    ROOT,
    checkpoint,
    children,
    end_processes,
    gapless_histories,
    rows,
    stop_with_ctrl_c,
    swarm_cmd,
    wait_for,
    wait_started,
)

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("agent_start", ["fork", "exec"])
def test_launch_three_agents_completes_with_everything_in_the_run_directory(tmp_path, agent_start):
    out = tmp_path / "three"
    proc = subprocess.run(
        swarm_cmd(out, 3, "--evaluations", "2", "--steps", "150", "--agent-start", agent_start),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    try:
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout.strip() == str(out)
        assert "rerun" in proc.stderr and "complete" in proc.stderr
        # however short the run: the world says at once that the clock has started
        assert "all 3 robots joined at tick 0" in proc.stderr
        # the closing line: the run's last tick and robots, though its agents have left, and
        # the agents that left once their reports were written
        closing = r"tick 300: 3 robots, \d+ ticks/s on average, 3/3 agents done, 6/6 evaluations"
        assert re.search(closing, proc.stderr), proc.stderr[-3000:]
        # forked agents: one spawner, whose children they are; else each its own python
        agents = {n: p for n, p in children(out).items() if n.startswith("agent")}
        assert len(agents) == 3
        assert ("spawner" in children(out)) == (agent_start == "fork")
        assert (out / "logs/spawner.log").exists() == (agent_start == "fork")
        if agent_start == "fork":  # the agents' lines in their own logs, in their own name
            assert "agent-" not in (out / "logs/spawner.log").read_text()
        for name in agents:
            assert f"{name} INFO robots" in (out / f"logs/{name}.log").read_text()
        world_log = (out / "logs/world.log").read_text()
        # the clock starts once all three robots are in, however long each agent took to load
        assert "3 robots joined: the clock starts" in world_log
        assert "starting without the others" not in world_log
        # a finished agent leaves the barrier at once: nobody waits for it to time out
        assert world_log.count("finished: out of the barrier") == 3
        assert "missed tick" not in world_log
        for name in ("config.toml", "evaluations.csv", "recording.rrd", "summary.json"):
            assert (out / name).exists(), name
        got = {(int(r["robot_id"]), int(r["evaluation"])) for r in rows(out)}
        assert got == {(r, e) for r in range(3) for e in range(2)} and len(rows(out)) == 6
        summary = json.loads((out / "summary.json").read_text())
        assert summary["complete"] and summary["rows"] == 6
        assert set(summary["patrolling_percent"]) == {"8", "16", "20"}
        config = (out / "config.toml").read_text()
        assert "[swarm]" in config and "git_commit" in config
        # the recording, read back with Rerun's own API
        static, counts, robots_per_row = set(), {}, set()
        for chunk in RrdReader(str(out / "recording.rrd")).stream():
            if chunk.is_static:
                static.add(chunk.entity_path)
                continue
            counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
            if chunk.entity_path == "/arena/robots":
                batch = chunk.to_record_batch()
                col = next(c for c in batch.schema.names if c.endswith("positions"))
                robots_per_row |= {len(v) for v in batch.column(col).to_pylist()}
        assert {"/arena/walls", "/arena/goal"} <= static
        # all three from the first tick; fewer only as finished agents leave at the end
        assert counts["/arena/robots"] > 10 and max(robots_per_row) == 3
        for r in range(3):
            assert counts[f"/fitness/{r}"] == 2
            assert counts[f"/sigma/{r}"] == 2
        assert counts["/arena/heatmap"] >= 1
    finally:
        end_processes(out, None)


def test_the_report_reads_a_swarm_run_directory(tmp_path):
    """One results layout: the report of a swarm's run directory, as of a replicate one."""
    out = tmp_path / "swarm"
    proc = subprocess.run(
        swarm_cmd(out, 2, "--evaluations", "3", "--steps", "150", "--fitness", "novelty"),
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    end_processes(out, None)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out / "evaluations.csv") as fh:  # every robot's rows, in one table
        combined = list(csv.DictReader(fh))
    assert [(r["arena"], r["fitness_name"], r["robot_id"]) for r in combined[:1]] == [
        ("hard", "novelty", "0")
    ] and len(combined) == 6
    own = rows(out)  # the per-robot files: the combined table keeps their fitness values
    assert [r["fitness"] for r in combined] == [r["fitness"] for r in own]
    assert all(float(r["fitness"]) >= 0 for r in combined)
    report = subprocess.run(
        [sys.executable, "-m", "experiments", "report", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert report.returncode == 0, report.stderr[-3000:]
    table = (out / "report/table1.md").read_text()
    novelty = [ln for ln in table.splitlines() if ln.startswith("| best100 | novelty | ours")]
    assert len(novelty) == 3  # one per cell side
    paper = table.splitlines()[table.splitlines().index(novelty[0]) + 1]
    assert paper.startswith("| | | paper |") and "55.35 (4.66)" in paper  # the paper: hard l=2
    assert "a swarm of 2 robots" in (out / "report/index.md").read_text()
    assert (out / "report/fig3-hard.png").stat().st_size > 1000
    assert "| hard | novelty |" in (out / "report/model.md").read_text()


def _swarm_and_replicate(tmp_path, fitness, budget, *swarm_args):
    """An isolated lockstep paper-protocol swarm and runs 0 and 1 of replicate, with the same
    arena, fitness, budget and seed; returns (swarm rows by robot, replicate rows by run)."""
    swarm = tmp_path / "swarm"
    proc = subprocess.run(
        swarm_cmd(
            swarm,
            *swarm_args,
            "--mode",
            "isolated",
            "--protocol",
            "paper",
            "--fitness",
            fitness,
            "--act-timeout",
            "60",
            *budget,
        ),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    end_processes(swarm, None)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rep = tmp_path / "rep"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "experiments",
            "replicate",
            "--out",
            str(rep),
            "--runs",
            "2",
            "--arenas",
            "hard",
            "--fitnesses",
            fitness,
            "--workers",
            "1",
            *budget,
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=300,
    )
    swarm_rows, rep_rows = {}, {}
    for k in (0, 1):
        with open(rep / f"hard/{fitness}/run-{k:02d}/evaluations.csv") as fh:
            rep_rows[k] = list(csv.DictReader(fh))
        swarm_rows[k] = sorted(
            (r for r in rows(swarm) if int(r["robot_id"]) == k), key=lambda r: int(r["evaluation"])
        )
    return swarm_rows, rep_rows


def test_an_isolated_swarm_stepped_agent_by_agent_equals_runs_0_and_1_of_replicate(tmp_path):
    """Own shards: each agent's robots step as soon as its act is in, up to a tick ahead."""
    budget = ["--evaluations", "4", "--steps", "150", "--seed", "5"]
    got, expected = _swarm_and_replicate(
        tmp_path, "discovery", budget, 2, "--own-shard-robots", "1"
    )
    fields = ("fitness", "sigma", "sms_count", "end_x", "end_y")
    for k in (0, 1):
        assert [tuple(r[f] for f in fields) for r in got[k]] == [
            tuple(r[f] for f in fields) for r in expected[k]
        ]
    assert "missed tick" not in (tmp_path / "swarm/logs/world.log").read_text()


def _freeze_agent_1_and_finish(proc, out):
    """Once a first evaluation is written, agent-1 frozen 0.7 s (under its 1 s liveliness
    lease); the run must complete with agent-1 a member throughout. Returns the world's log."""
    wait_for(lambda: len(rows(out)) >= 1, 120, "a first evaluation")
    victim = children(out)["agent-1"]
    os.kill(victim, signal.SIGSTOP)
    time.sleep(0.7)
    os.kill(victim, signal.SIGCONT)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    world = (out / "logs/world.log").read_text()
    until_done = world[: world.index("agent agent-1 finished")]
    assert "agent agent-1 left" not in until_done  # it stayed a member: its lease held
    return world


@pytest.mark.parametrize("mode", ["shared", "isolated"])
def test_a_frozen_agent_is_left_out_then_taken_back_and_nothing_is_lost(launched, mode):
    """Frozen for longer than the act timeout but less than its liveliness lease (1 s): the
    world leaves it out of the barrier, its probe's answer brings it back."""
    start, out = launched
    own = ["--own-shard-robots", "1"] if mode == "isolated" else []
    # 10 evaluations: the freeze, after the first, comes thousands of ticks before the end,
    # however loaded the machine (with 4, a slow poll once froze an agent already done)
    evaluations = 10
    proc = start(
        3, "--evaluations", str(evaluations), "--steps", "300", "--mode", mode,
        "--act-timeout", "0.25", *own,
    )  # fmt: skip
    world = _freeze_agent_1_and_finish(proc, out)
    assert "agent agent-1 missed tick" in world
    assert "agent agent-1 is back in the barrier" in world
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(3) for e in range(evaluations)]


class StatusTicks:
    """The world's status ticks as they come, from a client session of our own."""

    def __init__(self, endpoint, run_id):
        from swarm_protocol import codec
        from swarm_protocol.keys import Keys
        from swarm_protocol.node import SessionOptions, open_session

        self.seen: list[tuple[float, int]] = []
        self.session = open_session(SessionOptions("client", connect=(endpoint,)))
        self.session.declare_subscriber(
            Keys(run_id).status,
            lambda s: self.seen.append(
                (time.monotonic(), codec.decode(s.payload.to_bytes(), "status").tick)
            ),
        )

    def latest(self) -> int:
        return self.seen[-1][1] if self.seen else -1

    def close(self) -> None:
        self.session.close()


def test_a_world_waiting_for_robots_that_never_come_starts_after_its_timeout(tmp_path):
    """--start-robots 2 with one agent: after --start-timeout the clock runs with that one."""
    from operations.processes import Child, free_port, stop_all

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = tmp_path / "config.toml"
    cfg.write_text("[run]\nevaluations = 1000\nsteps = 50\n")
    common = [sys.executable, "-m", "--run-id", "wait", "--config", str(cfg)]
    world = Child("world", [*common[:2], "world_server", *common[2:], "--listen", endpoint,
                            "--start-robots", "2", "--start-timeout", "10",
                            "--snapshot-every", "0"], tmp_path / "world.log")  # fmt: skip
    agent = Child("agent", [*common[:2], "robot_agent", *common[2:], "--robot-id", "0",
                            "--fitness", "displacement", "--connect", endpoint],
                  tmp_path / "agent.log")  # fmt: skip
    try:
        started = time.monotonic()  # the world's timeout counts from its own start
        world.start()
        wait_for(lambda: b"READY" in world.log.read_bytes(), 60, "the world")
        agent.start()
        wait_for(
            lambda: (
                b"1 of 2 robots joined within 10 s: starting without the others"
                in world.log.read_bytes()
            ),
            60,
            "the start timeout",
        )
        log = world.log.read_bytes()
        assert log.index(b"agent agent-0 joined") < log.index(b"starting without the others")
        assert time.monotonic() - started >= 10.0  # not before its timeout
        # and the clock runs with the lone robot: the world's status shows ticks going up
        ticks = StatusTicks(endpoint, "wait")
        try:
            wait_for(lambda: ticks.latest() >= 0, 10, "a status")
            first = ticks.latest()
            wait_for(lambda: ticks.latest() > first + 20, 10, "the ticks to go up")
        finally:
            ticks.close()
    finally:
        stop_all([agent, world])


def test_an_agent_killed_with_minus_9_is_restarted_and_nothing_is_lost(launched):
    start, out = launched
    proc = start(3, "--evaluations", "6", "--steps", "300", "--mode", "shared")
    wait_for(lambda: checkpoint(out, 1)[0] >= 1, 120, "robot 1's checkpoint")
    info = json.loads((out / "pids.json").read_text())
    victim = info["children"]["agent-1"]
    before = len(rows(out))
    os.kill(victim, signal.SIGKILL)
    killed_at = time.monotonic()
    # the others keep going: new evaluations of robots 0 and 2 arrive
    wait_for(
        lambda: len([r for r in rows(out) if r["robot_id"] != "1"]) > before,
        60,
        "the other robots to go on",
    )
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    assert "agent-1 exited with -9; restart 1" in stderr
    got = [(int(r["robot_id"]), int(r["evaluation"])) for r in rows(out)]
    assert sorted(got) == [(r, e) for r in range(3) for e in range(6)]  # no gap, no twice
    assert time.monotonic() - killed_at < 300


def test_an_agent_stopped_with_ctrl_c_exits_quietly_and_resumes(launched):
    start, out = launched
    proc = start(2, "--evaluations", "6", "--steps", "300")
    wait_for(lambda: checkpoint(out, 1)[0] >= 1, 120, "robot 1's checkpoint")
    os.kill(children(out)["agent-1"], signal.SIGINT)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    assert "agent-1 exited with 1; restart 1" in stderr  # unfinished, so restarted
    assert "Traceback" not in (out / "logs/agent-1.log").read_text()
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(2) for e in range(6)]


def test_the_barrier_drops_a_dead_agent_within_a_second(launched):
    import datetime as dt

    start, out = launched
    start(3, "--evaluations", "50", "--steps", "400")
    wait_started(out, 5)
    wait_for(lambda: len(rows(out)) >= 1, 120, "progress")
    info = json.loads((out / "pids.json").read_text())
    ticks = StatusTicks(info["endpoint"], info["run_id"])
    try:
        wait_for(lambda: ticks.latest() >= 0, 10, "a status")
        os.kill(info["children"]["agent-2"], signal.SIGKILL)
        killed, killed_wall = time.monotonic(), dt.datetime.now()
        at_kill = ticks.latest()
        world_log = out / "logs/world.log"
        left = wait_for(
            lambda: re.search(r"^(\S+ \S+) world INFO agent agent-2 left", world_log.read_text(),
                              re.M),
            10, "the world to drop agent-2",
        )  # fmt: skip
        when = dt.datetime.strptime(left.group(1), "%Y-%m-%d %H:%M:%S,%f")
        assert (when - killed_wall).total_seconds() < 1.0  # out of the barrier within a second
        # and the others tick on
        wait_for(lambda: ticks.latest() > at_kill + 20, 10, "the others to tick on")
        assert time.monotonic() - killed < 10
    finally:
        ticks.close()


def test_garbage_on_every_key_is_dropped_and_counted(launched):
    from swarm_protocol.keys import Keys
    from swarm_protocol.node import SessionOptions, open_session

    start, out = launched
    # a run longer than the test (stopped with Ctrl-C once the garbage is done), so that the
    # garbage flows for seconds however fast the machine
    proc = start(
        2,
        "--evaluations",
        "100000",
        "--steps",
        "500",
        "--fitness",
        "discovery",
        "--inherit",
        "swarm",
        "--config",
        str(_share_every_config(out.parent)),
    )
    wait_started(out, 4)
    info = json.loads((out / "pids.json").read_text())
    keys = Keys(info["run_id"])
    session = open_session(SessionOptions("client", connect=(info["endpoint"],)))
    logs = {name: out / f"logs/{name}.log" for name in ("world", "observer", "agent-0")}

    def logged(name, text):
        return logs[name].exists() and text in logs[name].read_text()

    # garbage sent before an agent subscribes reaches nobody: begin when the clock starts
    wait_for(lambda: logged("world", "the clock starts"), 120, "the agents to join")
    rng = np.random.default_rng(0)
    targets = [
        keys.act("agent-0"),
        keys.act("agent-1"),
        keys.act("ghost"),
        keys.sense("agent-0"),
        keys.sense("agent-1"),
        keys.eval(0),
        keys.eval(7),
        keys.trace(1),
        keys.sms(0),
        keys.sms(1),
        keys.snapshot,
        keys.status,
    ]
    from swarm_protocol import codec
    from swarm_protocol.messages import EvalReport

    payloads = [
        b"",
        b"\xff\xfe garbage",
        rng.bytes(512),
        rng.bytes(300_000),
        codec.packb({"v": 1, "k": "act", "tick": 1}),
        codec.packb([1, 2, 3]),
        codec.encode(EvalReport(5, 0, 1, float("nan"), 0.0, 0.2, "first", False, 0, 1)),
        codec.packb({"v": 99, "k": "sense"}),
    ]

    def every_node_dropped_some():
        return all(logged(name, "dropping a bad message") for name in logs)

    try:
        start = time.monotonic()
        sent = 0
        # at least 2 s of it, until every node has logged a drop (or 60 s have passed)
        while proc.poll() is None and time.monotonic() - start < 60:
            if time.monotonic() - start > 2 and every_node_dropped_some():
                break
            for key in targets:
                session.put(key, payloads[sent % len(payloads)])
                sent += 1
            time.sleep(0.01)
    finally:
        session.close()
    assert proc.poll() is None, "the run ended before the garbage did"
    done = len(rows(out))
    wait_for(lambda: len(rows(out)) >= done + 4, 120, "two evaluations a robot after the garbage")
    stderr = stop_with_ctrl_c(proc)
    gapless_histories(out, 2, at_least=2)
    summary = json.loads((out / "summary.json").read_text())
    why = f"{stderr[-2000:]}\nobserver.log:\n{logs['observer'].read_text()[-2000:]}"
    assert sum(summary["drops"]["world"].values()) > 0, why
    assert sum(summary["drops"]["observer"].values()) > 0, why
    agent_log = (out / "logs/agent-0.log").read_text()
    assert "dropping a bad message" in agent_log, why
    # the discovery tables did travel: robot 0 holds robot 1's own visits, robot 1 robot 0's
    from swarm_protocol import codec as c

    for me, other in ((0, "1"), (1, "0")):
        saved = c.unpackb(checkpoint(out, me)[1])
        fitness_state = c.unpackb(saved["agent"])["fitness"]
        assert other in fitness_state["received"]


def _share_every_config(directory):
    path = directory / "share.toml"
    path.write_text("[fitness.discovery]\nshare_every = 1\n")
    return path


def test_a_flood_of_garbage_at_ten_times_the_message_rate_changes_nothing(launched):
    """Every subscribed key flooded with garbage at 10x its normal rate for 10 seconds: ten
    garbage acts and senses for every tick the world makes meanwhile, ten for every snapshot,
    ten a second on the once-a-second keys."""
    from swarm_protocol import codec
    from swarm_protocol.errors import MessageError
    from swarm_protocol.keys import Keys
    from swarm_protocol.node import SessionOptions, open_session

    start, out = launched
    # a run longer than the test, stopped with Ctrl-C two seconds after the flood: the world's
    # drops reach summary.json through its once-a-second status
    proc = start(2, "--evaluations", "100000", "--steps", "500")
    wait_started(out, 4)
    info = json.loads((out / "pids.json").read_text())
    keys = Keys(info["run_id"])
    session = open_session(SessionOptions("client", connect=(info["endpoint"],)))
    statuses = []  # (arrival, status)

    def on_status(sample):
        with contextlib.suppress(MessageError):  # our own garbage: the status key is flooded too
            statuses.append((time.monotonic(), codec.decode(sample.payload.to_bytes(), "status")))

    sub = session.declare_subscriber(keys.status, on_status)
    wait_for(
        lambda: any(s.ticks_per_s > 0 and len(s.robot_ids) == 2 for _, s in statuses),
        60,
        "the normal tick rate",
    )

    def tick_at(when):
        """The world's tick at monotonic time `when`, interpolated between its statuses."""
        (t_a, a), (t_b, b) = next(
            (statuses[i], statuses[i + 1])
            for i in range(len(statuses) - 1)
            if statuses[i][0] <= when <= statuses[i + 1][0]
        )
        return a.tick + (b.tick - a.tick) * (when - t_a) / (t_b - t_a)

    # normal rates, per tick: senses and acts once a tick, snapshots every 10 ticks; per
    # second: status, evaluation reports, traces, tables (about once a second)
    per_tick = {
        keys.act("agent-0"): 1.0,
        keys.act("agent-1"): 1.0,
        keys.sense("agent-0"): 1.0,
        keys.sense("agent-1"): 1.0,
        keys.act("intruder"): 1.0,
        keys.snapshot: 0.1,
    }
    per_second = {
        key: 1.0 for key in (keys.eval(0), keys.eval(1), keys.trace(0), keys.trace(1), keys.sms(0))
    }
    per_second[keys.status] = 1.0
    pubs = {key: session.declare_publisher(key) for key in (*per_tick, *per_second)}
    rng = np.random.default_rng(1)
    garbage = [rng.bytes(n) for n in (1, 17, 256, 4096)] + [codec.packb({"v": 1})]
    sent = dict.fromkeys(pubs, 0)
    t0 = time.monotonic()
    # paced on the world's own progress: its last tick rate, integrated over the flood (the
    # flood takes CPU from the world, and on a loaded machine its rate falls)
    ticks = 0.0
    last = t0
    try:
        while (now := time.monotonic()) - t0 < 10 and proc.poll() is None:
            ticks += statuses[-1][1].ticks_per_s * (now - last)
            last = now
            for key, pub in pubs.items():
                due = 10 * (
                    per_tick[key] * ticks if key in per_tick else per_second[key] * (now - t0)
                )
                while sent[key] < int(due):
                    pub.put(garbage[sent[key] % len(garbage)])
                    sent[key] += 1
            time.sleep(0.001)
        t1 = time.monotonic()
        assert proc.poll() is None, "the run ended before the flood did"
        wait_for(lambda: statuses[-1][0] > t1 + 2, 15, "two statuses after the flood")
    finally:
        for pub in pubs.values():
            pub.undeclare()
        sub.undeclare()
        session.close()
    stop_with_ctrl_c(proc)
    flood_ticks = tick_at(t1) - tick_at(t0)
    assert flood_ticks > 0
    for key, n in sent.items():  # we did flood every key at about 10x its rate
        due = per_tick[key] * flood_ticks if key in per_tick else per_second[key] * (t1 - t0)
        assert n >= 0.8 * 10 * due, (key, n, due)
    gapless_histories(out, 2, at_least=1)
    summary = json.loads((out / "summary.json").read_text())
    acts = sum(n for k, n in sent.items() if k.endswith("/act"))
    assert sum(summary["drops"]["world"].values()) >= 0.9 * acts  # every bad act counted
    assert sum(summary["drops"]["observer"].values()) > 0


def test_agents_hosting_several_robots(tmp_path):
    out = tmp_path / "k3"
    proc = subprocess.run(
        swarm_cmd(out, 2, "--robots-per-agent", "3", "--evaluations", "2", "--steps", "150"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    end_processes(out, None)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(6) for e in range(2)]
    assert (out / "logs/agent-3.log").exists() and not (out / "logs/agent-1.log").exists()


def test_one_agent_hosting_two_robots_equals_runs_0_and_1_of_replicate(tmp_path):
    budget = ["--evaluations", "3", "--steps", "200", "--seed", "11"]
    got, expected = _swarm_and_replicate(tmp_path, "novelty", budget, 1, "--robots-per-agent", "2")
    fields = ("fitness", "end_x", "end_y")
    for k in (0, 1):
        assert [tuple(r[f] for f in fields) for r in got[k]] == [
            tuple(r[f] for f in fields) for r in expected[k]
        ]


def test_the_realtime_clock_ticks_at_its_rate_and_completes(tmp_path):
    out = tmp_path / "rt"
    start = time.monotonic()
    proc = subprocess.run(
        swarm_cmd(
            out, 2, "--clock", "realtime", "--rate", "100", "--evaluations", "3", "--steps", "200"
        ),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    elapsed = time.monotonic() - start
    end_processes(out, None)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(2) for e in range(3)]
    assert elapsed >= 600 / 100  # 3 x 200 ticks at 100 ticks/s cannot take less than 6 s
    # the world's clock, not the robots', ran the show: an evaluation ends at the world's tick
    # of its last step, never earlier than its step count allows (ticks count from 0), later
    # if the robot missed ticks
    for r in rows(out):
        assert int(r["tick"]) >= (int(r["evaluation"]) + 1) * 200 - 1


def test_a_realtime_agent_that_catches_up_in_a_burst_loses_no_evaluation(launched):
    """Frozen for 0.7 s (under its 1 s lease) while the realtime clock runs on, an agent then
    answers its backlog of 70 senses in a burst: more than an evaluation of 50 steps, so the
    act of an evaluation's last step is replaced by later ones before the world steps it."""
    start, out = launched
    proc = start(
        2,
        "--clock",
        "realtime",
        "--rate",
        "100",
        "--evaluations",
        "6",
        "--steps",
        "50",
        "--observer-wait",
        "20",
    )
    _freeze_agent_1_and_finish(proc, out)
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(2) for e in range(6)]


def test_a_killed_launcher_leaves_no_process_behind(launched):
    start, out = launched
    proc = start(2, "--evaluations", "50", "--steps", "500")
    wait_started(out, 4)
    pids = children(out)
    proc.kill()  # SIGKILL: the launcher cannot clean up
    proc.wait(timeout=10)

    def all_gone():
        for pid in pids.values():
            try:
                os.kill(pid, 0)
                status = Path(f"/proc/{pid}/status").read_text().lower()
                if "zombie" not in status:
                    return False
            except (ProcessLookupError, FileNotFoundError):
                continue
        return True

    wait_for(all_gone, 30, "the children to follow their launcher")


def test_a_swarm_stopped_with_ctrl_c_again_and_again_resumes_to_every_row_once(launched):
    """Each Ctrl-C lands at another moment of an evaluation: one at its end stops the world
    and the observer together while the observer holds the world's trace, the agent's
    report in its checkpoint (the observer keeps such traces in the run directory)."""
    start, out = launched
    args = ("--evaluations", "30", "--steps", "100", "--observer-wait", "30")
    for _ in range(3):
        before = len(rows(out))
        proc = start(4, *args)
        # rows of this run: its launcher is past its start, where Ctrl-C stops the swarm
        wait_for(lambda before=before: len(rows(out)) >= before + 8, 120, "8 more rows")
        stop_with_ctrl_c(proc)
    assert len(rows(out)) < 4 * 30  # each run was stopped before its end
    proc = start(4, *args)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(4) for e in range(30)]  # no gap, no twice
