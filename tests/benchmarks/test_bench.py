"""The pipeline bench's clock: the times of a run's evaluation ends, from the runner itself."""

import time

from benchmarks.bench import _run_arena_s


def test_the_pipeline_bench_times_every_evaluation_end_of_the_last_run_to_report_it():
    ends: dict[int, float] = {}
    before = time.perf_counter()
    took = _run_arena_s(["displacement", "curiosity"], 2, 40, 3, ends=ends)
    after = time.perf_counter()
    assert sorted(ends) == [1, 2, 3]  # one time per evaluation, not per run or per robot
    assert before < ends[1] < ends[2] < ends[3] < after
    assert ends[3] - ends[1] < took
