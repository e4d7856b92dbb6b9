"""Faults with real processes: world and observer killed and restarted, a full disk."""

import contextlib
import csv
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from swarm_protocol import codec
from tests import rrd
from tests.integration.conftest import ROOT, checkpoint, children, rows, wait_for

pytestmark = pytest.mark.integration


def _exactly_once(out, robots, evaluations):
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(robots) for e in range(evaluations)]


def _csv_is_whole(out):
    """Every robot's evaluations.csv ends with a whole row."""
    paths = list(out.glob("*/*/run-*/evaluations.csv"))
    assert paths
    for path in paths:
        text = path.read_text()
        assert text.endswith("\n")
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            assert all(len(row) == len(header) for row in reader)


def test_world_killed_and_restarted_the_run_goes_on(launched):
    start, out = launched
    proc = start(3, "--evaluations", "6", "--steps", "300")
    wait_for(lambda: len(rows(out)) >= 3, 180, "a few evaluations")
    os.kill(children(out)["world"], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=400)
    assert proc.returncode == 0, stderr[-3000:]
    assert "world exited with -9; restart 1" in stderr
    _exactly_once(out, 3, 6)  # none lost, none counted twice
    _csv_is_whole(out)
    assert sum(1 for _ in RrdReader(str(out / "recording.rrd")).stream()) > 0
    events = [t[0] for t in rrd.rows(out / "recording.rrd", "events", "TextLog:text")]
    assert any(e.startswith("the world restarted") for e in events)  # in the recording's log
    agent_log = (out / "logs/agent-0.log").read_text()
    assert "evaluations restart from evaluation" in agent_log  # the cut-short one is redone


def test_observer_killed_and_restarted_continues_its_files(launched):
    start, out = launched
    proc = start(3, "--evaluations", "6", "--steps", "300")
    wait_for(lambda: len(rows(out)) >= 4, 180, "a few evaluations")
    os.kill(children(out)["observer"], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=400)
    assert proc.returncode == 0, stderr[-3000:]
    assert "observer exited with -9; restart 1" in stderr
    _csv_is_whole(out)
    _exactly_once(out, 3, 6)  # reports of evaluations ended meanwhile were re-sent
    first, second = out / "recording.rrd", out / "recording-2.rrd"
    for path in (first, second):
        entities = {c.entity_path for c in RrdReader(str(path)).stream()}
        assert "/arena/walls" in entities  # each file opens on its own, with the arena
    # the restarted observer's recording starts with the series of the rows it already had
    series = sum(
        c.num_rows
        for c in RrdReader(str(second)).stream()
        if c.entity_path.startswith("/fitness/") and not c.is_static
    )
    assert series == 18


def _evaluation_of(out, robot):
    return checkpoint(out, robot)[0]


def test_an_observer_away_for_hundreds_of_evaluations_loses_no_row(launched):
    """Frozen while both robots run 300+ evaluations, then killed and restarted: world and
    agents kept every trace and report it had not acknowledged, and give them all again."""
    start, out = launched
    proc = start(2, "--evaluations", "400", "--steps", "20", "--mode", "isolated")
    wait_for(lambda: len(rows(out)) >= 2, 180, "the first evaluations")
    observer = children(out)["observer"]
    os.kill(observer, signal.SIGSTOP)
    try:
        for robot in (0, 1):
            wait_for(
                lambda r=robot: _evaluation_of(out, r) >= 300,
                240,
                f"robot {robot} to run 300 evaluations",
            )
        assert len(rows(out)) < 100  # the frozen observer wrote nothing meanwhile
    finally:
        os.kill(observer, signal.SIGKILL)
    _, stderr = proc.communicate(timeout=400)
    assert proc.returncode == 0, stderr[-3000:]
    _csv_is_whole(out)
    _exactly_once(out, 2, 400)


def test_an_observer_that_never_comes_back_ends_the_run_incomplete_not_hung(launched):
    """The agents finish and give up waiting for a frozen observer; the launcher then stops
    everything and says the run is INCOMPLETE instead of waiting for ever."""
    start, out = launched
    proc = start(
        2, "--evaluations", "3", "--steps", "200", "--observer-wait", "3", "--observer-grace", "3"
    )
    wait_for(lambda: len(rows(out)) >= 1, 180, "the first evaluation")
    pids = children(out)
    os.kill(pids["observer"], signal.SIGSTOP)
    _, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 1, stderr[-3000:]
    assert "every agent finished, but the observer has reported only" in stderr
    assert "run INCOMPLETE" in stderr
    for pid in pids.values():  # the frozen observer included
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


@contextlib.contextmanager
def small_disk(path, size):
    path.mkdir()
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here to fill a disk: {proc.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _fill(path):
    with contextlib.suppress(OSError), open(path / "filler", "wb") as fh:
        while True:
            fh.write(b"\0" * 65536)
            fh.flush()


@pytest.mark.root  # mounts a small tmpfs to fill it
def test_a_full_disk_mid_run_stops_the_swarm_with_checkpoints_intact(tmp_path):
    with small_disk(tmp_path / "disk", "64m") as disk:
        out = disk / "run"
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "experiments",
                "swarm",
                "2",
                "--out",
                str(out),
                "--evaluations",
                "200",
                "--steps",
                "200",
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            wait_for(lambda: len(rows(out)) >= 2, 180, "a first evaluation")
            _fill(disk)
            _, stderr = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode != 0
        assert "could not write" in stderr and "run INCOMPLETE" in stderr
        for robot in (0, 1):
            done, state = checkpoint(out, robot)  # whole: written atomically
            assert done >= 1 and codec.unpackb(state)["reports"]
        for pid in children(out).values():
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)  # nothing left running


def test_a_launcher_that_cannot_write_stops_the_run_cleanly(launched):
    """The launcher's own writes (pids.json, on each restart) failing: a clear error, the
    run INCOMPLETE, nothing left running; not a traceback."""
    start, out = launched
    proc = start(2, "--evaluations", "50", "--steps", "200")
    wait_for(lambda: len(rows(out)) >= 2, 180, "a first evaluation")
    pids = children(out)
    (out / "pids.json.tmp").mkdir()  # pids.json can no longer be replaced
    os.kill(pids["agent-0"], signal.SIGKILL)  # the launcher restarts it: and records its pid
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stderr[-3000:]
    assert "the launcher could not write" in stderr and "run INCOMPLETE" in stderr
    assert "Traceback" not in stderr
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    # nor the restarted agent, whose pid never reached pids.json
    running = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        with contextlib.suppress(OSError):
            if str(out).encode() in cmdline.read_bytes():
                running.append(cmdline.parent.name)
    assert running == []
    _csv_is_whole(out)


@pytest.mark.root  # mounts a small tmpfs to fill it
def test_a_full_disk_stops_replicate_and_a_rerun_resumes(tmp_path):
    args = [
        "--runs",
        "1",
        "--evaluations",
        "30",
        "--steps",
        "200",
        "--arenas",
        "hard",
        "--workers",
        "1",
    ]
    reference = tmp_path / "reference"
    subprocess.run(
        [sys.executable, "-m", "experiments", "replicate", "--out", str(reference), *args],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=300,
    )
    with small_disk(tmp_path / "disk", "16m") as disk:
        out = disk / "run"
        proc = subprocess.Popen(
            [sys.executable, "-m", "experiments", "replicate", "--out", str(out), *args],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        target = out / "hard/curiosity/run-00/evaluations.csv"
        try:
            wait_for(
                lambda: target.exists() and len(target.read_text().splitlines()) > 3,
                180,
                "progress",
            )
            _fill(disk)
            _, stderr = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 3, stderr[-2000:]
        assert "No space left on device" in stderr and "rerun the same command" in stderr
        (disk / "filler").unlink()
        subprocess.run(
            [sys.executable, "-m", "experiments", "replicate", "--out", str(out), *args],
            cwd=ROOT,
            check=True,
            capture_output=True,
            timeout=300,
        )
        for fit in ("curiosity", "discovery", "displacement", "novelty"):
            rel = f"hard/{fit}/run-00/evaluations.csv"
            assert (out / rel).read_bytes() == (reference / rel).read_bytes()


def test_an_unwritable_run_directory_is_a_clear_error_at_start(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    for cmd in (["replicate", "--runs", "1"], ["swarm", "1"]):
        proc = subprocess.run(
            [sys.executable, "-m", "experiments", *cmd, "--out", str(blocker / "run")],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 3 and "cannot write results" in proc.stderr
        assert "Not a directory" in proc.stderr
