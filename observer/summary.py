"""From run directories to the paper's numbers, for both shells: the one place they are made.

A results root (a replicate directory, or a swarm's run directory) holds one run directory
per robot, ``<arena>/<fitness>/run-<NN>`` (`observer.results`). `load_run` reads one (its
evaluations.csv and visits); `run_metrics` computes, for each cell side, the patrolling p(l)
of the ``best100`` and ``all`` sets; `summarise` averages over the runs of each (arena,
fitness) in the column layout of the paper's Table 1 plus a ``cell`` column, so our summary
and the paper's table join directly. `write_summary` writes ``per_run.csv``, ``summary.csv``
and ``evaluations.csv`` (every run's rows in one table, with its arena, fitness and robot
id) at the root: what ``replicate`` writes at its end, and the observer when a swarm ends.

Arenas are named by their directory label (`swarm_protocol.files.arena_label`); a custom arena
file is found through `arenas`, label -> the file, which callers take from the run's config.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from observer.metrics import (
    SELECTIONS,
    MetricsConfig,
    mean_std,
    patrolling,
    select,
    step_counts,
    visit_counts,
)
from observer.results import COLUMNS, RunTable, format_row
from swarm_protocol.files import arena_label, run_directory
from world_server.arena import Arena, load_arena
from world_server.trace import FINE_CELL_UNITS, coarsen_all

SUMMARY_COLUMNS = ("selection", "fitness", "arena", "l", "cell", "mean", "std", "runs")
PER_RUN_COLUMNS = ("selection", "fitness", "arena", "l", "cell", "run", "p")
# the fitness function's name is `fitness_name`: `fitness` is each row's fitness value
COMBINED_COLUMNS = ("arena", "fitness_name", "robot_id", *COLUMNS)


@dataclass(frozen=True, order=True)
class Job:
    """One run: a fitness in an arena (by its label), run (robot) k."""

    arena: str
    fitness: str
    run: int

    def directory(self, root: Path) -> Path:
        return run_directory(root, self.arena, self.fitness, self.run)


def arena_of(job: Job, arenas: Mapping[str, str] | None = None) -> Arena:
    label = arena_label(job.arena)
    return load_arena((arenas or {}).get(label, job.arena))


@dataclass
class RunData:
    job: Job
    arena: Arena
    table: dict[str, np.ndarray]
    fine_cells: list[np.ndarray]
    fine_steps: list[np.ndarray] | None = None  # the steps in each cell, when loaded

    @property
    def evaluations(self) -> int:
        return len(self.fine_cells)


def load_run(
    root: Path, job: Job, arenas: Mapping[str, str] | None = None, *, steps: bool = False
) -> RunData:
    """One run's table and visits; with `steps`, also the steps spent in each visited cell
    (what ``[metrics] visits = "steps"`` counts)."""
    files = RunTable(job.directory(root))
    table = files.read_table()
    visits = files.read_visits()
    n = min(len(visits), len(table["evaluation"]))
    fine_steps = files.read_visits(steps=True)[:n] if steps else None
    if fine_steps is not None and len(fine_steps) < n:
        n = len(fine_steps)
    return RunData(
        job, arena_of(job, arenas), {k: v[:n] for k, v in table.items()}, visits[:n],
        None if fine_steps is None else fine_steps[:n],
    )  # fmt: skip


def coarse_cells(run: RunData, side: float) -> list[np.ndarray]:
    fine, coarse = run.arena.grid(FINE_CELL_UNITS), run.arena.grid(side)
    return coarsen_all(run.fine_cells, fine, coarse)


def run_counts(
    run: RunData, side: float, selection: str, best_count: int, visits: str = "individuals"
) -> np.ndarray:
    """Per-cell visit counts of one run's selected individuals: how many entered each cell,
    or with ``visits="steps"`` how many time steps they spent in it."""
    idx = select(run.table["fitness"], selection, best_count)
    return _counts(run, side, idx, visits, coarse_cells(run, side) if visits != "steps" else None)


def _counts(
    run: RunData, side: float, idx: np.ndarray, visits: str, cells: list[np.ndarray] | None
) -> np.ndarray:
    grid = run.arena.grid(side)
    if visits == "steps":
        if run.fine_steps is None:
            raise ValueError("visits = 'steps' needs the run loaded with steps=True")
        return step_counts(
            [run.fine_cells[i] for i in idx], [run.fine_steps[i] for i in idx],
            run.arena.grid(FINE_CELL_UNITS), grid,
        )  # fmt: skip
    return visit_counts([cells[i] for i in idx], grid)


def run_metrics(run: RunData, metrics: MetricsConfig) -> list[dict]:
    rows = []
    arena = run.arena
    for side in metrics.cell_sides:
        grid = arena.grid(side)
        cells = coarse_cells(run, side) if metrics.visits != "steps" else None
        for selection in SELECTIONS:
            idx = select(run.table["fitness"], selection, metrics.best_count)
            counts = _counts(run, side, idx, metrics.visits, cells)
            for lv, p in patrolling(counts, grid, metrics.levels).items():
                rows.append(
                    {
                        "selection": selection,
                        "fitness": run.job.fitness,
                        "arena": run.job.arena,
                        "l": lv,
                        "cell": side,
                        "run": run.job.run,
                        "p": p,
                    }
                )
    return rows


def discover_jobs(root: Path) -> list[Job]:
    """Every run directory under `root` (``<arena>/<fitness>/run-<k>``)."""
    jobs = []
    for path in sorted(Path(root).glob("*/*/run-*")):
        if (path / "evaluations.csv").exists():
            jobs.append(
                Job(path.parent.parent.name, path.parent.name, int(path.name.split("-")[1]))
            )
    return jobs


def summarise(per_run: list[dict]) -> list[dict]:
    groups: dict[tuple, list[float]] = {}
    for r in per_run:
        groups.setdefault((r["selection"], r["fitness"], r["arena"], r["l"], r["cell"]), []).append(
            r["p"]
        )
    out = []
    for (sel, fit, arena, lv, cell), values in sorted(groups.items()):
        m, s = mean_std(values)
        out.append(
            {
                "selection": sel,
                "fitness": fit,
                "arena": arena,
                "l": lv,
                "cell": cell,
                "mean": round(m, 2),
                "std": round(s, 2),
                "runs": len(values),
            }
        )
    return out


def write_csv(path: Path, rows: list[dict], columns: Iterable[str]) -> None:
    cols = list(columns)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def write_summary(
    root: Path,
    metrics: MetricsConfig,
    arenas: Mapping[str, str] | None = None,
    runs: list[RunData] | None = None,
) -> tuple[list[dict], list[dict]]:
    """``per_run.csv``, ``summary.csv`` and the combined ``evaluations.csv`` of every run
    directory under `root` (or of `runs`, already loaded); returns the per-run rows and the
    summary's."""
    if runs is None:
        steps = metrics.visits == "steps"
        runs = [load_run(root, job, arenas, steps=steps) for job in discover_jobs(root)]
    per_run = [row for run in runs for row in run_metrics(run, metrics)]
    write_csv(Path(root) / "per_run.csv", per_run, PER_RUN_COLUMNS)
    summary = summarise(per_run)
    write_csv(Path(root) / "summary.csv", summary, SUMMARY_COLUMNS)
    write_combined(root, [run.job for run in runs])
    return per_run, summary


def write_combined(root: Path, jobs: Iterable[Job]) -> None:
    """Every run's rows in one table, ``<root>/evaluations.csv``: the run directories' rows
    (they are the results; this is their concatenation) with the arena, the fitness
    function's name (`fitness_name`; `fitness` stays the row's value) and the robot id."""
    path = Path(root) / "evaluations.csv"
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as out:
        out.write(",".join(COMBINED_COLUMNS) + "\n")
        for job in jobs:
            with open(job.directory(root) / "evaluations.csv", newline="") as fh:
                for row in csv.DictReader(fh):
                    if row.get("tick") in (None, ""):
                        continue  # a torn last line
                    row.update(arena=job.arena, fitness_name=job.fitness, robot_id=job.run)
                    out.write(format_row(row, COMBINED_COLUMNS))
    tmp.replace(path)
