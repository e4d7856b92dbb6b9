"""What a run directory records of the code that made it."""

import subprocess

from experiments import provenance


def test_a_process_reports_the_commit_it_started_with(monkeypatch):
    heads = iter(["a" * 40, "b" * 40])  # HEAD moves between the two questions

    def git(cmd, **kwargs):
        out = next(heads) if cmd[1] == "rev-parse" else ""
        return subprocess.CompletedProcess(cmd, 0, stdout=out + "\n", stderr="")

    provenance.git_commit.cache_clear()
    monkeypatch.setattr(provenance.subprocess, "run", git)
    try:
        first = provenance.git_commit()
        assert first == "a" * 40
        assert provenance.git_commit() == first  # the second commit is not reported
        assert provenance.extended_meta({}, "grown")["history"][0].split()[1] == f"({first}):"
    finally:
        provenance.git_commit.cache_clear()
