"""Batches of runs as tasks, run in local processes or on a Dask cluster (DESIGN.md section 9).

A `Task` is a batch of runs of one config that one process steps together (`run_arena`, one
arena at a time), as ``replicate`` has always batched them, so a worker keeps the vectorised
speed. Every run writes its own run directory and checkpoints itself after every evaluation,
so a task is idempotent: run again (after a crash, a Ctrl-C, or a Dask worker that died with
it) it resumes each of its runs from its last checkpoint and ends with the same bytes as an
uninterrupted run.

`execute` runs tasks with one progress bar over all of them (robot-steps, with the time left).
Progress is read off the run directories (the newest checkpoint of each run), not sent by the
workers: it works the same for local processes and for Dask workers on other hosts that share
the output directory.

- Local: ``workers`` spawned processes (`concurrent.futures.ProcessPoolExecutor`).
- Dask: ``scheduler`` is the address of a running ``dask scheduler`` (``tcp://host:8786``);
  the tasks are submitted to it and run by whatever ``dask worker`` processes it has. A task
  whose worker dies is rescheduled by Dask on another worker and resumes from its runs'
  checkpoints; a task that raises is retried `RETRIES` times. The workers must see the output
  directory at the same path (a shared file system) and run the same code.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from experiments.config import ExperimentConfig
from experiments.runner import run_arena
from observer.summary import Job
from swarm_protocol.files import Checkpoints

RETRIES = 2  # a task that raises is run again this many times on a cluster
POLL_S = 1.0

__all__ = ["Progress", "Task", "evaluations_done", "execute", "run_task"]


@dataclass(frozen=True)
class Task:
    """Runs of one config, stepped together in one process; their directories under `root`."""

    config: ExperimentConfig
    root: str
    jobs: tuple[Job, ...]
    record: bool = False

    @property
    def robot_steps(self) -> int:
        return len(self.jobs) * self.config.run.evaluations * self.config.run.steps


def run_task(task: Task) -> int:
    """Run (or resume) every run of `task` to the end of its budget; returns how many."""
    by_arena: dict[str, list[Job]] = defaultdict(list)
    for j in task.jobs:
        by_arena[j.arena].append(j)
    for jobs in by_arena.values():
        run_arena(jobs, task.config, Path(task.root), record=task.record)
    return len(task.jobs)


def evaluations_done(root: Path, job: Job) -> int:
    """How many evaluations the run has checkpointed (0 before its first)."""
    directory = job.directory(root)
    if not directory.is_dir():
        return 0
    return Checkpoints(directory).evaluations()


class Progress:
    """One bar over every task of a command, from the run directories' checkpoints: the
    robot-steps left to simulate and the time that leaves. A run counts from `offset`
    evaluations (a final stage's run starts from stage 1's); `pending` is an estimate of what
    is still to be planned (a final stage before its variants are chosen).

    Without a terminal (a background job, a log file) there is no bar: every `log_every_s`
    seconds a line says how far it is, the rate and the time left."""

    def __init__(
        self, *, desc: str = "robot-steps", pending: int = 0, log_every_s: float = 300.0
    ) -> None:
        self.runs: list[tuple[Path, Job, int, int, int]] = []
        self.pending = pending
        self.done = 0
        self.desc = desc
        self.log_every_s = log_every_s
        self.bar = tqdm(
            total=pending, unit="step", unit_scale=True, desc=desc, dynamic_ncols=True,
            disable=not sys.stderr.isatty(), smoothing=0.05,
        )  # fmt: skip
        self._started = self._logged = time.monotonic()
        self._done_before = 0  # what earlier sessions did: not this one's rate

    @property
    def total(self) -> int:
        return self.pending + sum((e - off) * steps for _, _, steps, e, off in self.runs)

    def add(self, tasks: Sequence[Task], *, offset: int = 0, pending: int = 0) -> None:
        """Count `tasks`' runs too (what they have already done counts as done, without
        making the rate look faster); `pending` replaces the estimate of what is to come."""
        self.runs += [(Path(t.root), j, t.config.run.steps, t.config.run.evaluations, offset)
                      for t in tasks for j in t.jobs]  # fmt: skip
        self.pending = pending
        already = self._count() - self.done
        self.done += already
        self._done_before += already
        if self.bar.disable:  # not a terminal: a disabled tqdm holds no counts
            return
        self.bar.total = self.total
        self.bar.n += already  # no update(): a resumed stage's done work is not this rate
        self.bar.initial += already
        self.bar.last_print_n = self.bar.n
        self.bar.refresh()

    def _count(self) -> int:
        return sum(
            max(0, min(evaluations_done(root, job), evals) - off) * steps
            for root, job, steps, evals, off in self.runs
        )

    def update(self) -> None:
        if self.bar.disable:
            if time.monotonic() - self._logged >= self.log_every_s:
                self.done = self._count()
                self._log()
            return
        done = self._count()
        if done > self.done:
            self.bar.update(done - self.done)
            self.done = done

    def _log(self) -> None:
        self._logged = now = time.monotonic()
        total = max(self.total, 1)
        rate = (self.done - self._done_before) / max(now - self._started, 1e-9)
        left = (total - self.done) / rate if rate > 0 else float("inf")
        when = "?" if left == float("inf") else f"{left / 3600:.1f} h" if left > 5400 else (
            f"{left / 60:.0f} min")  # fmt: skip
        print(
            f"{self.desc}: {self.done / total:.0%} ({self.done:,} of {total:,} robot-steps), "
            f"{rate:,.0f} robot-steps/s, about {when} left",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.bar.disable:
            self.done = self._count()
            if self.runs:
                self._log()
        else:
            self.update()
        self.bar.close()


def execute(
    tasks: Sequence[Task],
    *,
    workers: int,
    scheduler: str | None = None,
    desc: str = "robot-steps",
    progress: Progress | None = None,
) -> None:
    """Run every task to its end: in `workers` local processes, or on the Dask cluster whose
    scheduler is at `scheduler`. Raises the first task's error (an `OSError` as it is: a full
    disk is the caller's to report) after stopping the others; Ctrl-C stops them all. The
    progress shows on `progress` (the caller's, counting these tasks) or a bar of its own."""
    tasks = [t for t in tasks if t.jobs]
    own = progress is None
    if own:
        progress = Progress(desc=desc)
        progress.add(tasks)
    try:
        if tasks and scheduler:
            _on_dask(tasks, scheduler, progress)
        elif tasks:
            _locally(tasks, workers, progress)
    finally:
        if own:
            progress.close()
        else:
            progress.update()


def _locally(tasks: Sequence[Task], workers: int, progress: Progress) -> None:
    pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(tasks))),
                               mp_context=mp.get_context("spawn"))  # fmt: skip
    futures = []
    try:
        futures += [pool.submit(run_task, t) for t in tasks]  # a Ctrl-C here stops them too
        pending = set(futures)
        while pending:
            done, pending = wait_futures(pending, timeout=POLL_S, return_when=FIRST_EXCEPTION)
            progress.update()
            for f in done:
                f.result()  # raises a task's error here
    except BaseException:
        for f in futures:
            f.cancel()
        for proc in list(getattr(pool, "_processes", {}).values()):  # stop the runs now
            if proc.is_alive():
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _on_dask(tasks: Sequence[Task], address: str, progress: Progress) -> None:
    from dask.distributed import Client  # only a cluster run needs dask

    with Client(address, timeout="30s", set_as_default=False) as client:
        futures = client.map(run_task, tasks, pure=False, retries=RETRIES)
        try:
            while True:
                states = [f.status for f in futures]
                for f, state in zip(futures, states, strict=True):
                    if state in ("error", "cancelled"):
                        f.result()  # raises the task's error (after its retries) here
                progress.update()
                if all(state == "finished" for state in states):
                    return
                time.sleep(POLL_S)
        except BaseException:
            client.cancel(futures)
            raise
