"""A swarm's Rerun recording with real processes: written to its file and streamed live to a
listening viewer (a stand-in, ``rerun --save``, that writes what it receives), with its
blueprint, its rays, and the sms of the recorded evaluations as the agents assigned them."""

import os
import socket
import subprocess

import numpy as np
import pytest

from operations.processes import free_port
from operations.viewer import has_display, start_viewer, viewer_binary
from tests import rrd
from tests.integration.conftest import ROOT, end_processes, swarm_cmd, wait_for

pytestmark = pytest.mark.integration


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_a_swarm_recording_goes_to_its_file_and_to_a_live_viewer(tmp_path):
    port = free_port()
    live = tmp_path / "live.rrd"
    env = {
        **os.environ,
        "XDG_CONFIG_HOME": str(tmp_path / "c"),
        "XDG_DATA_HOME": str(tmp_path / "d"),
    }
    viewer = subprocess.Popen(
        [viewer_binary(), "--save", str(live), "--port", str(port), "--bind", "127.0.0.1"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    out = tmp_path / "run"
    try:
        wait_for(lambda: _listening(port), 30, "the stand-in viewer listening")
        steps = 120
        proc = subprocess.run(
            swarm_cmd(
                out, 2, "--evaluations", "6", "--steps", str(steps), "--fitness", "discovery",
                "--record-sms-every", "3", "--viewer-url", f"rerun+http://127.0.0.1:{port}/proxy",
            ),
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        path = out / "recording.rrd"
        found = rrd.archetypes(path)
        rrd.check_entities(found)
        views = {(v["class"], v["origin"]) for v in rrd.views(path)}
        assert {("2D", "arena"), ("TimeSeries", "fitness"), ("TextLog", "events")} <= views
        # the rays: 8 segments a robot in every logged pose
        rays = rrd.rows(path, "arena/rays", "LineStrips2D:strips")
        robots = rrd.rows(path, "arena/robots", "Points2D:positions")
        assert rays and len(rays) == len(robots)
        assert all(len(r) == 8 * len(p) for r, p in zip(rays, robots, strict=True))
        for robot in (0, 1):
            # evaluations 0 and 3: one point a step, class id = the state the step joined
            sms = rrd.points(path, f"arena/sms/{robot}")
            assert [len(xy) for xy, _ in sms] == [steps, steps]
            new = [
                r[0]["buffer"] for r in rrd.rows(path, f"clusters/{robot}/new", "BarChart:values")
            ]
            assert len(new) == 2
            for (_, ids), counts in zip(sms, new, strict=True):
                # a new state's visits all come from this evaluation's steps
                seen = np.bincount(ids, minlength=len(counts))
                fresh = np.flatnonzero(np.array(counts) > 0)
                assert seen[fresh].tolist() == np.array(counts)[fresh].tolist()
            # evaluation 3 started from the lineage's table: its inherited states apart
            inherited = rrd.rows(path, f"clusters/{robot}/inherited", "BarChart:values")
            assert len(inherited) == 1 and sum(inherited[0][0]["buffer"]) > 0
        events = [t[0] for t in rrd.rows(path, "events", "TextLog:text")]
        assert "agent-0 joined" in events and "agent-1 joined" in events
        assert any(e.startswith("run complete: 12 of 12") for e in events)
        fitness_rows = len(rrd.rows(path, "fitness/0", "Scalars:scalars"))
        assert fitness_rows == 6
    finally:
        end_processes(out, None)
        viewer.terminate()
        try:
            viewer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait(timeout=10)
    # what the viewer received: the same recording, blueprint included
    assert {v["origin"] for v in rrd.views(live)} >= {"arena", "fitness", "events"}
    streamed = rrd.archetypes(live)
    assert {"arena/walls", "arena/robots", "arena/rays", "arena/sms/0", "events"} <= set(streamed)
    assert len(rrd.rows(live, "fitness/0", "Scalars:scalars")) == fitness_rows


def test_without_a_display_the_viewer_option_says_so_and_starts_nothing(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    started = []
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: started.append(a))
    assert not has_display() and start_viewer(ROOT / "x.rrd") is None
    assert started == []
    err = capsys.readouterr().err
    assert "no display" in err and "x.rrd" in err and "--viewer-url" in err
    assert has_display({"DISPLAY": ":0"}) and has_display({"WAYLAND_DISPLAY": "wayland-0"})
