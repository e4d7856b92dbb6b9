"""``experiments sweep``: variants as replicate directories, shared runs, the final stage,
resume after Ctrl-C, the study's report."""

import csv
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from swarm_protocol.files import Checkpoints
from tests.analysis.conftest import STUDY, VARIANTS, command, sweep, variants_only

pytestmark = pytest.mark.processes  # runs the command line
ROOT = Path(__file__).resolve().parents[2]


def _summary(directory):
    return (directory / "summary.csv").read_bytes()


def test_every_variant_is_a_replicate_directory_and_shares_the_runs_it_can(swept):
    for name in VARIANTS:
        d = swept / name
        assert (d / "config.toml").exists() and (d / "summary.csv").exists()
        assert (d / "report/index.md").exists() and (d / "report/claims.md").exists()
    assert "epsilon = 0.3" in (swept / "curiosity-eps-0.3/config.toml").read_text()
    # the visit-definition variant reads the baseline's runs: every run is a link
    steps_runs = sorted((swept / "visits-steps").glob("*/*/run-*"))
    assert len(steps_runs) == 8 and all(p.is_symlink() for p in steps_runs)
    assert all(p.resolve() == (swept / "baseline" / p.relative_to(swept / "visits-steps"))
               .resolve() for p in steps_runs)  # fmt: skip
    # the epsilon variant simulates curiosity only
    eps = swept / "curiosity-eps-0.3"
    assert len(list(eps.glob("*/curiosity/run-*"))) == 2
    assert not any(p.is_symlink() for p in eps.glob("*/curiosity/run-*"))
    assert len(list(eps.glob("*/*/run-*"))) == 8
    assert all(p.is_symlink() for p in eps.glob("*/*/run-*") if p.parent.name != "curiosity")
    rel = "medium/curiosity/run-00/evaluations.csv"
    assert (eps / rel).read_bytes() != (swept / "baseline" / rel).read_bytes()
    # same runs, another count: the summaries differ
    assert _summary(swept / "visits-steps") != _summary(swept / "baseline")
    closest = (swept / "closest.txt").read_text().split()
    assert len(closest) == 1 and closest[0] in VARIANTS[1:]
    assert sorted(p.name for p in (swept / "final").iterdir()) == sorted(["baseline", *closest])


def test_the_final_stage_equals_a_replicate_run_at_its_budget(swept, tmp_path):
    out = tmp_path / "rep"
    subprocess.run(
        command("replicate", "--out", out, "--arenas", "medium", "--runs", 2,
                "--evaluations", 5, "--steps", 250),
        cwd=ROOT, capture_output=True, text=True, timeout=600, check=True,
    )  # fmt: skip
    final = swept / "final/baseline"
    assert _summary(final) == _summary(out)
    for rel in ("medium/curiosity/run-01", "medium/novelty/run-00"):
        for name in ("evaluations.csv", "visits.bin", "visits.steps"):
            assert (final / rel / name).read_bytes() == (out / rel / name).read_bytes()


def test_the_study_report_sets_every_variant_beside_the_paper(swept):
    index = (swept / "report/index.md").read_text()
    for name in VARIANTS:
        assert f"[{name}](../{name}/report/index.md)" in index
    assert "| *paper* | Table 1 |" in index and "## What the numbers say" in index
    assert "**Closest to Table 1:**" in index and "Hold in every variant" in index
    data = (swept / "report/p2-all-medium.png").read_bytes()
    assert data[:4] == b"\x89PNG" and len(data) > 10_000
    with open(swept / "report/variants.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["variant"] for r in rows if r["stage"] == "stage 1"] == list(VARIANTS)
    assert {r["stage"] for r in rows} == {"stage 1", "final"}
    assert all(0 <= float(r["distance"]) <= 100 for r in rows)
    claims = (swept / "baseline/report/claims.md").read_text()
    assert "p Holm" in claims and "A12" in claims and "claims hold" in claims


def test_report_on_a_sweep_rewrites_its_reports_and_publishes_them(swept, tmp_path):
    index = swept / "report/index.md"
    before = index.read_text()
    index.unlink()
    (swept / "baseline/report/claims.md").unlink()
    dest = tmp_path / "published"
    proc = subprocess.run(
        command("report", swept, "--publish", dest),
        cwd=ROOT, capture_output=True, text=True, timeout=600, check=True,
    )  # fmt: skip
    assert "published" in proc.stdout
    assert index.read_text() == before and (swept / "baseline/report/claims.md").exists()
    text = (dest / "index.md").read_text()
    for link in ("baseline/report/index.md", "study.toml", "variants.csv", "p2-all-medium.png"):
        assert f"]({link})" in text and (dest / link).exists(), link
    assert "](../" not in text
    assert (dest / "final/baseline/report/table1.md").exists()
    assert (dest / "curiosity-eps-0.3/summary.csv").read_bytes() == (
        swept / "curiosity-eps-0.3/summary.csv"
    ).read_bytes()
    assert not list(dest.rglob("evaluations.csv")) and not list(dest.rglob("visits.bin"))


def test_a_sweep_stopped_by_ctrl_c_resumes_to_the_same_results(swept, tmp_path):
    study = tmp_path / "baseline-only.toml"  # the reference's budget: the same baseline runs
    study.write_text(variants_only("baseline", final=False))
    out = tmp_path / "stopped"
    proc = subprocess.Popen(
        command("sweep", study, "--out", out, "--workers", 2), cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline:
            if list(out.glob("baseline/*/*/run-*/state-*.bin")):
                break
            time.sleep(0.001)
        else:
            pytest.fail("the sweep did not progress")
        # The runs take about 0.1 s from their first checkpoint to their last on a fast
        # machine: freeze the whole group at once, so the Ctrl-C lands inside them.
        os.killpg(proc.pid, signal.SIGSTOP)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the sweep's whole process group
        os.killpg(proc.pid, signal.SIGCONT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err
    assert _group_gone(proc.pid, within_s=15), _group(proc.pid)  # nothing of it is left
    assert not (out / "wall_time.txt").exists()  # it stopped in stage 1
    done = sorted(Checkpoints(run).read()[0] for run in out.glob("baseline/*/*/run-*"))
    assert done and min(done) < 4  # some run was cut short
    sweep(study, out)
    assert _summary(out / "baseline") == _summary(swept / "baseline")
    for rel in ("medium/curiosity/run-00", "medium/novelty/run-01"):
        for name in ("evaluations.csv", "visits.bin", "visits.steps"):
            got = (out / "baseline" / rel / name).read_bytes()
            assert got == (swept / "baseline" / rel / name).read_bytes(), (rel, name)
    sessions = (out / "sessions.csv").read_text().splitlines()
    assert len(sessions) == 3  # header, the stopped session, the resumed one
    with open(out / "wall_times.csv") as fh:  # the stopped stage's time counts too
        walls = [(r["stage"], r["ended"]) for r in csv.DictReader(fh)]
    assert walls == [("stage 1", "interrupted"), ("stage 1", "complete")]
    assert "over 2 session(s)" in (out / "wall_time.txt").read_text()


def test_a_pilot_extended_to_the_study_budget_equals_the_study_run_at_it(swept, tmp_path):
    study = tmp_path / "light.toml"  # the reference's budget; its baseline's runs alone
    study.write_text(variants_only("baseline", "visits-steps"))
    out = tmp_path / "pilot"
    sweep(study, out, "--evaluations", 2, "--final-evaluations", 3)
    stale = out / "final/curiosity-eps-0.3"  # as if the pilot had chosen another variant
    stale.mkdir()
    (stale / "config.toml").write_text("")
    proc = sweep(study, out)  # the file's budget: 4 evaluations, the final stage at 5
    assert "extending" in proc.stderr
    for name in ("baseline", "visits-steps", "final/baseline", "final/visits-steps"):
        assert _summary(out / name) == _summary(swept / name), name
    assert sorted(p.name for p in (out / "final").iterdir()) == ["baseline", "visits-steps"]
    for rel in ("medium/discovery/run-01", "medium/curiosity/run-00"):
        for name in ("evaluations.csv", "visits.bin"):
            got = (out / "final/baseline" / rel / name).read_bytes()
            assert got == (swept / "final/baseline" / rel / name).read_bytes(), (rel, name)
    sweep_toml = (out / "sweep.toml").read_text()
    assert "extended from 2 to 4 evaluations a run, final stage 3 to 5" in sweep_toml
    meta = tomllib.loads(sweep_toml)["meta"]  # the command that made it, and each extension's
    assert "--evaluations 2 --final-evaluations 3" in meta["command"]
    extension = command("sweep", study, "--out", out, "--workers", 2)  # what extended it
    extension = " ".join([Path(sys.executable).name, *extension[1:]])
    assert meta["history"][-1].endswith(f", by `{extension}`")
    assert "extended from 2 to 4 evaluations" in (out / "baseline/config.toml").read_text()
    assert "extended from 2 to 4 evaluations" in (out / "report/index.md").read_text()
    with open(out / "wall_times.csv") as fh:
        walls = [(r["stage"], r["evaluations"]) for r in csv.DictReader(fh)]
    assert walls == [("stage 1", "2"), ("final stage", "3"), ("stage 1", "4"), ("final stage", "5")]
    # fewer evaluations than it holds: refused
    proc = sweep(study, out, "--evaluations", 3, check=False)
    assert proc.returncode == 2 and "holds a different study (budget differ)" in proc.stderr


def _group(pgid):
    out = subprocess.run(["ps", "-eo", "pid,pgid,stat,cmd"], capture_output=True, text=True)
    return [ln for ln in out.stdout.splitlines() if ln.split()[1:2] == [str(pgid)]]


def _group_gone(pgid, within_s):
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def test_a_different_study_or_a_bad_one_is_refused(study_file, swept, tmp_path):
    other = tmp_path / "other.toml"
    other.write_text(STUDY.replace("runs = 2", "runs = 3"))
    proc = sweep(other, swept, check=False)
    assert proc.returncode == 2 and "holds a different study (budget, study differ)" in proc.stderr
    twice = tmp_path / "twice.toml"
    twice.write_text(STUDY + '[[variant]]\nname = "visits-steps"\n')
    proc = sweep(twice, tmp_path / "new", check=False)
    assert proc.returncode == 2 and "two variants are named 'visits-steps'" in proc.stderr
    assert not (tmp_path / "new").exists()
