"""A tiny study, swept once per test session: the reference of the sweep tests (local and
on a Dask cluster)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STUDY = """
[study]
name = "tiny"
description = "A tiny study for the tests."
[budget]
arenas = ["medium"]
runs = 2
evaluations = 4
steps = 250
[final]
evaluations = 5
closest = 1
[[variant]]
name = "baseline"
[[variant]]
name = "curiosity-eps-0.3"
factor = "curiosity epsilon"
set = { "fitness.curiosity.epsilon" = 0.3 }
[[variant]]
name = "visits-steps"
factor = "visit definition"
set = { "metrics.visits" = "steps" }
"""
VARIANTS = ("baseline", "curiosity-eps-0.3", "visits-steps")


def variants_only(*names, final=True):
    """The same budget with some of the variants (and no final stage unless `final`): its
    runs are the reference's, so a lighter sweep can be compared with it."""
    head, *blocks = STUDY.split("[[variant]]")
    if not final:
        head = head.replace("[final]\nevaluations = 5\nclosest = 1\n", "")
    kept = [b for b in blocks if b.split('"')[1] in names]
    return head + "".join("[[variant]]" + b for b in kept)


def command(name, *args):
    return [sys.executable, "-m", "experiments", name, *map(str, args)]


def sweep(study, out, *extra, check=True):
    return subprocess.run(
        command("sweep", study, "--out", out, "--workers", 2, *extra),
        cwd=ROOT, capture_output=True, text=True, timeout=600, check=check,
    )  # fmt: skip


@pytest.fixture(scope="session")
def study_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "tiny.toml"
    path.write_text(STUDY)
    return path


@pytest.fixture(scope="session")
def swept(study_file):
    out = study_file.parent / "out"
    sweep(study_file, out)
    return out
