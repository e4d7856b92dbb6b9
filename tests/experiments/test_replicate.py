"""The in-process protocol: files as the paper's runs need them, exact resume after a kill."""

import csv
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from observer.results import COLUMNS
from observer.summary import discover_jobs, load_run

pytestmark = pytest.mark.processes  # runs the command line
ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--runs", "2", "--evaluations", "20", "--steps", "300", "--workers", "2"]


def replicate(out, *extra, check=True):
    cmd = [sys.executable, "-m", "experiments", "replicate", "--out", str(out), *SMALL, *extra]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=check)


def report(directory, *, check=True, timeout=600):
    cmd = [sys.executable, "-m", "experiments", "report", str(directory)]
    return subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, check=check
    )


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "small"
    replicate(out)
    return out


def test_small_replicate_writes_every_run(small_run):
    jobs = discover_jobs(small_run)
    assert len(jobs) == 2 * 4 * 2
    for job in jobs:
        run = load_run(small_run, job)
        assert run.evaluations == 20
        assert list(run.table) == list(COLUMNS)
        assert run.table["evaluation"].tolist() == list(range(20))
        assert (run.table["tick"] == 300 * (run.table["evaluation"] + 1)).all()
        assert all(len(c) > 0 for c in run.fine_cells)
        assert (run.table["path_units"] > 0).any()
    text = (small_run / "config.toml").read_text()
    for needle in ("[run]", "[experiment]", "[meta]", "git_commit", "spawn_key", "numpy"):
        assert needle in text
    with open(small_run / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 4 * 2 * 3 * 3  # selection x fitness x arena x l x cell side
    assert all(0 <= float(r["mean"]) <= 100 for r in rows)


def test_same_seed_gives_identical_runs_and_the_fitnesses_share_initial_genomes(
    small_run, tmp_path
):
    again = tmp_path / "again"
    replicate(again, "--arenas", "hard", "--fitnesses", "curiosity")
    a = (small_run / "hard/curiosity/run-01/evaluations.csv").read_bytes()
    assert a == (again / "hard/curiosity/run-01/evaluations.csv").read_bytes()
    other = tmp_path / "other"
    replicate(other, "--arenas", "hard", "--fitnesses", "curiosity", "--seed", "5")
    assert a != (other / "hard/curiosity/run-01/evaluations.csv").read_bytes()


def test_a_different_experiment_in_the_same_directory_is_refused(small_run):
    proc = replicate(small_run, "--seed", "3", check=False)
    assert proc.returncode == 2
    assert "holds a different experiment" in proc.stderr and "--force" in proc.stderr


def test_a_run_extended_to_more_evaluations_equals_one_run_at_them(small_run, tmp_path):
    out = tmp_path / "extended"
    subset = ("--arenas", "hard", "--fitnesses", "curiosity,novelty")
    replicate(out, *subset, "--evaluations", "8")
    assert "evaluations = 8" in (out / "config.toml").read_text()
    proc = replicate(out, *subset)  # SMALL's 20 evaluations
    assert "extending" in proc.stderr and "continues from its last checkpoint" in proc.stderr
    for rel in ("hard/curiosity/run-00", "hard/novelty/run-01"):
        for name in ("evaluations.csv", "visits.bin", "visits.steps"):
            got = (out / rel / name).read_bytes()
            assert got == (small_run / rel / name).read_bytes(), (rel, name)
    text = (out / "config.toml").read_text()
    assert "evaluations = 20" in text and "extended from 8 to 20 evaluations" in text
    extension = " ".join(  # the history names the command that extended it
        [Path(sys.executable).name, "-m", "experiments", "replicate", "--out", str(out), *SMALL,
         *subset]
    )  # fmt: skip
    assert tomllib.loads(text)["meta"]["history"][-1].endswith(f", by `{extension}`")
    with open(out / "summary.csv") as fh:  # made again, at the new budget
        assert len(list(csv.DictReader(fh))) == 2 * 2 * 1 * 3 * 3
    # a run cannot be cut back to fewer evaluations, nor changed otherwise, without --force
    for other in (("--evaluations", "10"), ("--steps", "200")):
        proc = replicate(out, *subset, *other, check=False)
        assert proc.returncode == 2 and "holds a different experiment (run differ)" in proc.stderr


def test_killed_and_rerun_gives_the_uninterrupted_result(small_run, tmp_path):
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "experiments",
        "replicate",
        "--out",
        str(out),
        "--runs",
        "2",
        "--evaluations",
        "20",
        "--steps",
        "300",
        "--workers",
        "1",
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    target = out / "medium/curiosity/run-00/evaluations.csv"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            if target.exists() and len(target.read_text().splitlines()) >= 5:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the run did not progress")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the process group this test started
        proc.wait(timeout=30)
    partial = len(target.read_text().splitlines()) - 1
    assert 4 <= partial < 20
    subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=True)
    for job in discover_jobs(small_run):
        rel = job.directory(Path(".")) / "evaluations.csv"
        assert (out / rel).read_bytes() == (small_run / rel).read_bytes(), rel
    with open(out / "sessions.csv") as fh:
        sessions = list(csv.DictReader(fh))
    assert [s["resumed"] for s in sessions] == ["False", "True"]
    assert all(s["git_commit"] and s["started_utc"] for s in sessions)
    assert "the last of 2, see sessions.csv" in (out / "wall_time.txt").read_text()
    report(out)
    index = (out / "report/index.md").read_text()
    assert "written in 2 sessions" in index and "(resumed)" in index


def test_report_writes_table1_claims_model_and_figures(small_run):
    proc = report(small_run)
    assert "index.md" in proc.stdout
    folder = small_run / "report"
    table = (folder / "table1.md").read_text()
    for side in ("Cell side 8", "Cell side 16", "Cell side 20"):
        assert side in table
    # 2 selections x 4 fitnesses x (ours, paper, delta) rows per side, paper values included
    assert table.count("| best100 | curiosity | ours |") == 3
    assert "35.78 (9.04)" in table and "47.24 (3.75)" in table
    claims = (folder / "claims.md").read_text()
    assert claims.count("| yes |") + claims.count("| no |") >= 30
    assert "novelty > curiosity" in claims and "claims hold" in claims and "comparisons)" in claims
    assert "| p Holm | A12 |" in claims
    model = (folder / "model.md").read_text()
    assert model.count("| medium |") == 4 and model.count("| hard |") == 4
    for name in ("fig3-medium.png", "fig3-hard.png", "fitness-medium.png", "fitness-hard.png"):
        data = (folder / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert f"({name})" in (folder / "index.md").read_text()


def test_report_of_a_directory_without_runs_is_a_clear_error(tmp_path):
    proc = report(tmp_path, check=False, timeout=120)
    assert proc.returncode == 2 and "not a run directory" in proc.stderr


def test_a_recorded_replicate_gives_the_same_results_and_a_recording_per_run(small_run, tmp_path):
    from tests import rrd

    rec = tmp_path / "recorded"
    replicate(rec, "--arenas", "hard", "--fitnesses", "curiosity,displacement", "--record")
    for fitness in ("curiosity", "displacement"):
        for run in (0, 1):
            d = f"hard/{fitness}/run-{run:02d}"
            for name in ("evaluations.csv", "visits.bin", "visits.steps"):  # results unchanged
                assert (rec / d / name).read_bytes() == (small_run / d / name).read_bytes()
            path = rec / d / "recording.rrd"
            views = {v["origin"] for v in rrd.views(path)}
            assert {"arena", "fitness", "sigma", "sms_count", "restarts", "events"} <= views
            fitness_rows = rrd.rows(path, f"fitness/{run}", "Scalars:scalars")
            assert len(fitness_rows) == 20  # one a evaluation
            best = rrd.points(path, "arena/best")
            assert best and all(xy.shape == (300, 2) for xy, _ in best)  # a point a step
            if fitness == "curiosity":  # coloured by the cluster each step joined
                counts = rrd.rows(path, f"clusters/{run}/new", "BarChart:values")[-1][0]
                last = np.bincount(best[-1][1], minlength=len(counts["buffer"]))
                assert last.tolist() == counts["buffer"]
    index = report(rec).stdout and (rec / "report/index.md").read_text()
    assert "## Recordings" in index and "(../hard/curiosity/run-00/recording.rrd)" in index
