"""The pipeline bench's clock: the times of a run's evaluation ends, from the runner itself."""

import time

import experiments.runner
from benchmarks.bench import _run_arena_s


def test_the_pipeline_bench_times_every_evaluation_end_of_a_real_run():
    ends: dict[int, float] = {}
    before = time.perf_counter()
    took = _run_arena_s(["displacement", "curiosity"], 2, 40, 3, ends=ends)
    after = time.perf_counter()
    assert sorted(ends) == [1, 2, 3]  # the evaluations done, not the resume's 0
    assert before < ends[1] < ends[2] < ends[3] < after
    assert ends[3] - ends[1] < took


def test_an_evaluation_end_is_timed_when_the_last_run_reports_it(monkeypatch):
    """Every run reports each evaluation in turn: the time is that of the last report, so the
    span between two ends holds every run's ticks and reports, once."""
    reports = []

    def fake_run_arena(jobs, config, root, *, record, progress):
        for job in jobs:
            progress(job, 0, 0)  # what a fresh run reports before its first tick
        for done in (1, 2):
            for job in jobs:
                reports.append((done, time.perf_counter()))
                progress(job, done, done * config.run.steps)

    monkeypatch.setattr(experiments.runner, "run_arena", fake_run_arena)
    ends: dict[int, float] = {}
    _run_arena_s("displacement", 3, 10, 2, ends=ends)
    assert sorted(ends) == [1, 2]
    for done in (1, 2):
        stamps = [t for d, t in reports if d == done]
        assert len(stamps) == 3 and ends[done] > max(stamps)
    assert ends[1] < min(t for d, t in reports if d == 2)
