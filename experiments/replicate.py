"""``python -m experiments replicate``: the paper's protocol in-process, resumable.

Defaults are the paper's (section 4): the medium and hard arenas, the four fitnesses, 11 runs
of 2000 evaluations of T = 2000 steps, protocol ``paper``, isolated robots. The work is split
over ``--workers`` processes (one arena's runs per process when it divides evenly); each
process steps all its runs together. With ``--scheduler ADDRESS`` the same batches run on a
Dask cluster (`experiments.tasks`). Rerunning the same command on the same ``--out``
resumes from what is there and ends with the same results as an uninterrupted run.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
import tomllib
from pathlib import Path

from experiments.config import ExperimentConfig, load_config, to_toml
from experiments.provenance import (
    check_directory,
    extended_meta,
    grown,
    meta_table,
    read_sessions,
    record_session,
)
from experiments.runner import Job
from experiments.tasks import Task
from experiments.tasks import execute as run_tasks
from observer.summary import write_summary
from robot_agent.fitness import FITNESSES
from swarm_protocol.errors import ConfigError
from swarm_protocol.files import arena_label
from world_server.arena import load_arena

EXTRA_TABLES = ("experiment", "meta")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replicate",
        help="run the paper's protocol in-process",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run directory (default: runs/replicate-<date>); resumed if it exists",
    )
    p.add_argument(
        "--arenas", default=None, help="comma-separated arena names/files (default: medium,hard)"
    )
    p.add_argument(
        "--fitnesses", default=None, help=f"comma-separated (default: {','.join(FITNESSES)})"
    )
    p.add_argument("--runs", type=int, default=None, help="runs per (arena, fitness) (11)")
    p.add_argument("--evaluations", type=int, default=None, help="per run (default 2000)")
    p.add_argument("--steps", type=int, default=None, help="T, steps per evaluation (2000)")
    p.add_argument("--seed", type=int, default=None, help="master seed (default 0)")
    p.add_argument("--protocol", choices=("paper", "embodied"), default=None)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--config", type=Path, default=None, help="TOML overriding model numbers")
    p.add_argument("--force", action="store_true", help="overwrite a different experiment")
    p.add_argument(
        "--record",
        action="store_true",
        help="write each run's Rerun recording (run-NN/recording.rrd): the best individual's "
        "trajectory by sms cluster, heat maps, series per evaluation",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask cluster: the address of its scheduler (tcp://host:8786); its "
        "workers must see --out at the same path",
    )
    p.set_defaults(run=run)


def resolve(args: argparse.Namespace) -> tuple[ExperimentConfig, dict]:
    """The config and the experiment's cells: command line > --config file > paper defaults.

    A run directory's config.toml carries an ``[experiment]`` table (arenas, fitnesses, runs),
    so ``--config DIR/config.toml`` reruns exactly that experiment.
    """
    cfg, extras = load_config(args.config, extra_sections=EXTRA_TABLES)
    cfg = cfg.replace(
        "run",
        evaluations=args.evaluations,
        steps=args.steps,
        seed=args.seed,
        protocol=args.protocol,
    )
    saved = extras.get("experiment", {})
    defaults = {"arenas": ["medium", "hard"], "fitnesses": list(FITNESSES), "runs": 11}
    unknown_keys = sorted(set(saved) - set(defaults))
    if unknown_keys:
        raise ConfigError(f"{args.config} [experiment]: unknown key(s) {unknown_keys}")
    arenas = args.arenas.split(",") if args.arenas else saved.get("arenas", defaults["arenas"])
    fitnesses = (
        args.fitnesses.split(",")
        if args.fitnesses
        else saved.get("fitnesses", defaults["fitnesses"])
    )
    runs = args.runs if args.runs is not None else saved.get("runs", defaults["runs"])
    arenas, fitnesses = [a for a in arenas if a], [f for f in fitnesses if f]
    unknown = sorted(set(fitnesses) - set(FITNESSES))
    if unknown:
        raise ConfigError(f"--fitnesses: unknown {unknown}; known: {sorted(FITNESSES)}")
    for a in arenas:
        load_arena(a)  # a bad arena fails now, with its own message
    if not isinstance(runs, int) or runs < 1 or args.workers < 1:
        raise ConfigError("--runs and --workers must be >= 1")
    return cfg, {"arenas": arenas, "fitnesses": fitnesses, "runs": runs}


def prepare_directory(out: Path, cfg: ExperimentConfig, experiment: dict, *, force: bool) -> str:
    """Create or check `out`: ``"new"``, ``"resume"`` (the same experiment), or ``"extend"``:
    the same experiment with more evaluations a run, whose runs then continue from their last
    checkpoints (with the same results as runs started at the larger budget). The results of
    the smaller budget (summary.csv, per_run.csv, report/) are removed, and config.toml's
    ``[meta] history`` records the change."""
    new = tomllib.loads(to_toml(cfg, experiment=experiment))
    state, saved = check_directory(
        out, "config.toml", new, force=force, what="experiment", grows=grown("run", "evaluations")
    )
    if state == "resume":
        return state
    if state == "extend":
        before = saved["run"]["evaluations"]
        meta = extended_meta(
            saved.get("meta", {}), f"extended from {before} to {cfg.run.evaluations} evaluations"
        )
        for stale in ("summary.csv", "per_run.csv"):
            (out / stale).unlink(missing_ok=True)
        shutil.rmtree(out / "report", ignore_errors=True)
    else:
        meta = meta_table(cfg.run.seed, experiment["runs"])
    (out / "config.toml").write_text(to_toml(cfg, experiment=experiment, meta=meta))
    return state


def partition(jobs: list[Job], workers: int, *, shared: bool = False) -> list[list[Job]]:
    """Batches of runs, one process each. In a shared arena a batch's robots share the arena,
    so the batches are the arenas whatever `workers` says: the results must not depend on
    how many processes ran them."""
    jobs = sorted(jobs)
    if not jobs:
        return []
    if shared:
        return [[j for j in jobs if j.arena == a] for a in dict.fromkeys(j.arena for j in jobs)]
    size = -(-len(jobs) // workers)
    return [jobs[i : i + size] for i in range(0, len(jobs), size)]


def run(args: argparse.Namespace) -> int:
    cfg, experiment = resolve(args)
    out = args.out or Path("runs") / time.strftime("replicate-%Y%m%d-%H%M%S")
    state = prepare_directory(out, cfg, experiment, force=args.force)
    resumed = state != "new"
    jobs = [
        Job(a, f, k)
        for a in experiment["arenas"]
        for f in experiment["fitnesses"]
        for k in range(experiment["runs"])
    ]
    doing = {"new": "writing", "resume": "resuming", "extend": "extending"}[state]
    print(
        f"{doing} {out} ({len(jobs)} runs, {cfg.run.evaluations} evaluations x {cfg.run.steps} "
        f"steps{'; every run continues from its last checkpoint' if state == 'extend' else ''})",
        file=sys.stderr,
    )
    record_session(out, resumed)
    start = time.perf_counter()
    execute(
        jobs, cfg, out, workers=min(args.workers, len(jobs)), record=args.record,
        scheduler=args.scheduler,
    )  # fmt: skip
    wall = time.perf_counter() - start
    write_summary(out, cfg.metrics, {arena_label(a): a for a in experiment["arenas"]})
    sessions = len(read_sessions(out))
    (out / "wall_time.txt").write_text(
        f"{wall:.1f} s for {len(jobs)} runs in this session"
        + (f" (the last of {sessions}, see sessions.csv)" if sessions > 1 else "")
        + "\n"
    )
    print(
        f"done in {wall:.0f} s: {out}/summary.csv; report with python -m experiments report {out}",
        file=sys.stderr,
    )
    return 0


def tasks_of(
    jobs: list[Job], cfg: ExperimentConfig, root: Path, *, workers: int, record: bool = False
) -> list[Task]:
    """The experiment's runs as tasks: `partition`'s batches, split by arena."""
    tasks = []
    for chunk in partition(jobs, workers, shared=cfg.world.mode == "shared"):
        for arena in dict.fromkeys(j.arena for j in chunk):
            batch = tuple(j for j in chunk if j.arena == arena)
            tasks.append(Task(cfg, str(root), batch, record=record))
    return tasks


def execute(
    jobs: list[Job], cfg: ExperimentConfig, root: Path, *, workers: int, record: bool = False,
    scheduler: str | None = None,
) -> None:  # fmt: skip
    """Run the jobs over `workers` processes (or a Dask cluster), a progress bar on stderr."""
    tasks = tasks_of(jobs, cfg, root, workers=workers, record=record)
    try:
        run_tasks(tasks, workers=workers, scheduler=scheduler)
    except BaseException:
        print(f"\nstopped; rerun the same command to resume from {root}", file=sys.stderr)
        raise
