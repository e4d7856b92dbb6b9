"""From run directories to the paper's numbers: per-run metrics, summary.csv, pooled maps.

`load_run` reads one run (its evaluations.csv and visits); `run_metrics` computes, for each
cell side, the patrolling p(l) of the ``best100`` and ``all`` sets; `summarise` averages over
the runs of each (arena, fitness) in the column layout of the paper's Table 1 plus a ``cell``
column, so our summary and reference/table1.csv join directly.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.runner import Job
from observer.metrics import SELECTIONS, MetricsConfig, mean_std, patrolling, select, visit_counts
from observer.results import RunFiles
from world_server.arena import load_arena
from world_server.trace import FINE_CELL_UNITS, coarsen

SUMMARY_COLUMNS = ("selection", "fitness", "arena", "l", "cell", "mean", "std", "runs")


@dataclass
class RunData:
    job: Job
    table: dict[str, np.ndarray]
    fine_cells: list[np.ndarray]

    @property
    def evaluations(self) -> int:
        return len(self.fine_cells)


def load_run(root: Path, job: Job) -> RunData:
    files = RunFiles(job.directory(root))
    table = files.read_table()
    visits = files.read_visits()
    n = min(len(visits), len(table["evaluation"]))
    return RunData(job, {k: v[:n] for k, v in table.items()}, visits[:n])


def coarse_cells(run: RunData, side: float) -> list[np.ndarray]:
    arena = load_arena(run.job.arena)
    fine, coarse = arena.grid(FINE_CELL_UNITS), arena.grid(side)
    return [coarsen(c, fine, coarse) for c in run.fine_cells]


def run_counts(run: RunData, side: float, selection: str, best_count: int) -> np.ndarray:
    """Per-cell visit counts of one run's selected individuals."""
    idx = select(run.table["fitness"], selection, best_count)
    cells = coarse_cells(run, side)
    return visit_counts([cells[i] for i in idx], load_arena(run.job.arena).grid(side))


def run_metrics(run: RunData, metrics: MetricsConfig) -> list[dict]:
    rows = []
    arena = load_arena(run.job.arena)
    for side in metrics.cell_sides:
        grid = arena.grid(side)
        cells = coarse_cells(run, side)
        for selection in SELECTIONS:
            idx = select(run.table["fitness"], selection, metrics.best_count)
            counts = visit_counts([cells[i] for i in idx], grid)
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


def per_run_metrics(root: Path, jobs: Iterable[Job], metrics: MetricsConfig) -> list[dict]:
    rows = []
    for job in jobs:
        rows.extend(run_metrics(load_run(root, job), metrics))
    return rows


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


def write_summary(root: Path, metrics: MetricsConfig) -> list[dict]:
    jobs = discover_jobs(root)
    per_run = per_run_metrics(root, jobs, metrics)
    write_csv(
        Path(root) / "per_run.csv",
        per_run,
        ("selection", "fitness", "arena", "l", "cell", "run", "p"),
    )
    summary = summarise(per_run)
    write_csv(Path(root) / "summary.csv", summary, SUMMARY_COLUMNS)
    return summary
