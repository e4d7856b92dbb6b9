"""``python -m experiments sweep STUDY.toml --out DIR``: a sensitivity study (DESIGN.md section 9).

A study (`analysis.study`) is a base config, a budget and named variants of the config. Every
variant is a replicate directory of its own, ``DIR/<variant>/``, that ``experiments report``
reads like any other. The runs are tasks (`experiments.tasks`): in local processes, or with
``--scheduler ADDRESS`` on a Dask cluster whose workers share DIR.

- A run is computed once: two variants whose configs agree on everything a run's results
  depend on (`Variant.run_key`: not the analysis's cell sides and visit definition, not the
  other fitnesses' tables) share it, and the later variant's run directory is a relative
  symlink to the first one's. So the cell-side and visit-definition variants cost no
  simulation, and an epsilon variant simulates only its own fitness. (A shared run's
  ``cells_visited`` column counts cells of the side of the variant that ran it; the study's
  numbers are computed from the visits, at each variant's own side.)
- Stage 1 runs every variant at the budget. Then the distance of each variant to the paper's
  Table 1 is computed by the rule fixed in the study file before any run: the mean absolute
  difference over Table 1's 48 cells (p(2), p(5), p(10) of the best 100 and of all
  individuals, for each fitness and arena) at the variant's cell side. The final stage runs
  the baseline and the ``[final] closest`` nearest variants (ties: the study's order) at
  ``[final] evaluations``, in ``DIR/final/<variant>/``: their runs continue from stage 1's
  checkpoints, which give the same bytes as runs started afresh.
- A sweep resumes after a crash or Ctrl-C (rerun the same command); one progress bar covers
  the whole study, with the time left (without a terminal, a line every 5 minutes). A
  different study in the same DIR is refused.
- A pilot (``--evaluations N``, ``--final-evaluations N``) extends: the same study on the same
  DIR with a larger budget continues every run from its last checkpoint, with the same
  results as a study run at that budget from the start; the closest variants are chosen
  again, and ``sweep.toml`` records the change in its ``[meta] history``.
- At the end ``DIR/report/`` is written (`analysis.sweep_report`), and each variant's own
  report in ``DIR/<variant>/report/``.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import sys
import time
import tomllib
from pathlib import Path

import tomli_w

from analysis import sweep_report
from analysis.study import BASELINE, Study, Variant, load_study
from experiments.provenance import (
    check_directory,
    extended_meta,
    grown,
    meta_table,
    read_sessions,
    record_session,
)
from experiments.replicate import prepare_directory, tasks_of
from experiments.tasks import Progress, evaluations_done, execute
from observer.summary import Job, write_summary
from swarm_protocol.errors import ConfigError
from swarm_protocol.files import arena_label

FINAL = "final"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a sensitivity study: named variants of the config, each a replicate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("study", type=Path, help="the study file (experiments/studies/*.toml)")
    p.add_argument("--out", type=Path, default=None, help="default: runs/sweep-<name>-<date>")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a Dask scheduler (tcp://host:8786) whose workers see --out")  # fmt: skip
    p.add_argument("--evaluations", type=int, default=None,
                   help="override the study's [budget] evaluations (a pilot)")  # fmt: skip
    p.add_argument("--final-evaluations", type=int, default=None,
                   help="override [final] evaluations (0: no final stage)")  # fmt: skip
    p.add_argument("--runs", type=int, default=None, help="override the study's [budget] runs")
    p.add_argument("--force", action="store_true", help="overwrite a different study in --out")
    p.set_defaults(run=run)


def resolve(args: argparse.Namespace) -> Study:
    study = load_study(args.study)
    changes = {}
    for key in ("evaluations", "runs"):
        value = getattr(args, key)
        if value is not None:
            if value < 1:
                raise ConfigError(f"--{key} must be >= 1")
            changes[key] = value
    if changes:
        study = study.with_budget(**changes)
    final = study.final_evaluations if args.final_evaluations is None else args.final_evaluations
    study = study.with_final(final)  # checked against the budget as it now is
    if args.workers < 1:
        raise ConfigError("--workers must be >= 1")
    return study


def study_table(study: Study) -> dict:
    """What makes two sweeps the same study: the file, the budget and the final stage."""
    return {
        "study": {"name": study.name, "file": study.text},
        "budget": dict(study.budget.__dict__),
        "final": {"evaluations": study.final_evaluations, "closest": study.closest},
    }


def prepare(out: Path, study: Study, *, force: bool) -> str:
    """Create or check DIR: ``"new"``, ``"resume"`` (the same study), or ``"extend"``: the same
    study at a larger budget (more evaluations a run, or another final stage), whose runs
    continue from their checkpoints. Extended, the smaller budget's report and choice of
    variants are removed (they are made again), and sweep.toml's ``[meta] history`` records
    the change."""
    new = study_table(study)
    new["budget"] = {k: list(v) if isinstance(v, tuple) else v for k, v in new["budget"].items()}
    state, old = check_directory(
        out, "sweep.toml", new, force=force, what="study",
        grows=grown("budget", "evaluations", free=("final",)),
    )  # fmt: skip
    if state == "resume":
        return state
    if state == "extend":
        before, after = old["budget"]["evaluations"], study.budget.evaluations
        meta = extended_meta(
            old.get("meta", {}),
            f"extended from {before} to {after} evaluations a run, final stage "
            f"{old['final']['evaluations']} to {study.final_evaluations}",
        )
        (out / "closest.txt").unlink(missing_ok=True)
        shutil.rmtree(out / "report", ignore_errors=True)
        if study.final_evaluations < old["final"]["evaluations"]:
            shutil.rmtree(out / FINAL, ignore_errors=True)  # its runs are past the new budget
    else:
        (out / "study.toml").write_text(study.text)
        meta = meta_table(study.budget.seed, study.budget.runs)
    (out / "sweep.toml").write_text(tomli_w.dumps({**new, "meta": meta}))
    return state


def _link(directory: Path, job: Job, owner: Path) -> None:
    """`directory`'s run of `job` is `owner`'s: a relative symlink (the study can move)."""
    link = job.directory(directory)
    target = job.directory(owner)
    rel = os.path.relpath(target, link.parent)
    if link.is_symlink():
        if os.readlink(link) == rel:
            return
        link.unlink()
    elif link.exists():
        raise ConfigError(f"{link} should be the run of {owner.name} but is a directory")
    link.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(rel, link, target_is_directory=True)


def _seed(directory: Path, job: Job, earlier: Path) -> None:
    """Start a final-stage run from stage 1's run (its files up to its last checkpoint):
    resumed, it continues exactly as the same run would have without stopping. A final run
    behind stage 1's (a study extended to a larger budget) starts again from stage 1's."""
    dst, src = job.directory(directory), job.directory(earlier)
    if not src.exists() or (
        dst.exists() and evaluations_done(directory, job) >= evaluations_done(earlier, job)
    ):
        return
    tmp = dst.with_name(dst.name + ".seeding")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src.resolve(), tmp, ignore=shutil.ignore_patterns("*.tmp", "recording*"))
    if dst.exists():
        shutil.rmtree(dst)
    tmp.rename(dst)


def plan(
    study: Study, root: Path, variants: list[Variant], *, workers: int, earlier: Path | None
) -> tuple[list, dict[str, int]]:
    """Prepare each variant's directory and return the tasks of the runs it owns, and how
    many runs each variant computes itself."""
    owners: dict[str, Path] = {}
    tasks, owned_count = [], {}
    experiment = study.budget.experiment()
    for v in variants:
        directory = root / v.name
        prepare_directory(directory, v.config, experiment, force=False)
        owned = []
        for job in study.budget.jobs():
            key = v.run_key(job)
            if key in owners:
                _link(directory, job, owners[key])
                continue
            owners[key] = directory
            if earlier is not None:
                _seed(directory, job, earlier / v.name)
            owned.append(job)
        owned_count[v.name] = len(owned)
        tasks += tasks_of(owned, v.config, directory, workers=workers)
    return tasks, owned_count


WALL_FIELDS = ("session_started_utc", "stage", "evaluations", "seconds", "ended", "workers",
               "scheduler")  # fmt: skip


class WallTimes:
    """The study's wall time, stage by stage and session by session, in ``wall_times.csv``
    (a stage cut short by Ctrl-C or a crash counts too, as ``interrupted``); ``wall_time.txt``
    sums it up."""

    def __init__(self, out: Path, *, workers: int, scheduler: str | None) -> None:
        self.path = out / "wall_times.csv"
        self.session = read_sessions(out)[-1]["started_utc"]
        self.workers, self.scheduler = workers, scheduler or ""
        if not self.path.exists():
            self._write_rows([])  # the header

    def _write_rows(self, rows: list[dict]) -> None:
        new = not self.path.exists()
        with open(self.path, "a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=WALL_FIELDS)
            if new:
                writer.writeheader()
            writer.writerows(rows)

    def record(self, stage: str, evaluations: int, seconds: float, *, complete: bool) -> None:
        self._write_rows([{
            "session_started_utc": self.session, "stage": stage, "evaluations": evaluations,
            "seconds": f"{seconds:.1f}", "ended": "complete" if complete else "interrupted",
            "workers": self.workers, "scheduler": self.scheduler,
        }])  # fmt: skip

    def summary(self) -> str:
        with open(self.path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        totals: dict[str, float] = {}
        for r in rows:
            totals[r["stage"]] = totals.get(r["stage"], 0.0) + float(r["seconds"])
        sessions = len({r["session_started_utc"] for r in rows})
        where = f"the Dask cluster at {self.scheduler}" if self.scheduler else (
            f"{self.workers} local worker process(es)")  # fmt: skip
        return (
            "".join(f"{stage}: {t:.1f} s\n" for stage, t in totals.items())
            + f"in all: {sum(totals.values()):.1f} s over {sessions} session(s) "
            f"(wall_times.csv); the last with {where}\n"
        )


def run_stage(
    study: Study, root: Path, variants: list[Variant], *, workers: int, scheduler: str | None,
    progress: Progress, walls: WallTimes, earlier: Path | None = None, offset: int = 0,
    pending: int = 0, desc: str = "stage 1",
) -> None:  # fmt: skip
    """Run every variant of a stage to its end, then write each one's summary; the stage's
    wall time goes to `walls`, also when it is cut short."""
    root.mkdir(parents=True, exist_ok=True)
    tasks, owned = plan(study, root, variants, workers=workers, earlier=earlier)
    simulated = sum(owned.values())
    progress.bar.write(
        f"{desc}: {len(variants)} variants, {simulated} runs to simulate of "
        f"{len(variants) * len(study.budget.jobs())} ({study.budget.evaluations} evaluations x "
        f"{study.budget.steps} steps)",
        file=sys.stderr,
    )
    progress.add(tasks, offset=offset, pending=pending)
    started = time.perf_counter()
    complete = False
    try:
        execute(tasks, workers=workers, scheduler=scheduler, progress=progress)
        complete = True
    finally:
        wall = time.perf_counter() - started
        walls.record(desc, study.budget.evaluations, wall, complete=complete)
    arenas = {arena_label(a): a for a in study.budget.arenas}
    for v in variants:
        directory = root / v.name
        write_summary(directory, v.config.metrics, arenas)
        shared = len(study.budget.jobs()) - owned[v.name]
        (directory / "wall_time.txt").write_text(
            f"{wall:.1f} s for the stage's {len(variants)} variants together in this session "
            f"(see the study's wall_time.txt); this variant computed {owned[v.name]} runs and "
            f"shares {shared} with an earlier variant\n"
        )


def run(args: argparse.Namespace) -> int:
    study = resolve(args)
    out = args.out or Path("runs") / time.strftime(f"sweep-{study.name}-%Y%m%d-%H%M%S")
    state = prepare(out, study, force=args.force)
    record_session(out, state != "new")
    doing = {"new": "writing", "resume": "resuming", "extend": "extending"}[state]
    print(f"{doing} {out}: study {study.name!r}", file=sys.stderr)
    walls = WallTimes(out, workers=args.workers, scheduler=args.scheduler)
    b = study.budget
    has_final = study.final_evaluations > b.evaluations
    # until the final stage's variants are chosen, its size is an estimate: no shared runs
    final_steps = (1 + study.closest) * len(b.jobs()) * (study.final_evaluations - b.evaluations)
    progress = Progress(desc="study")
    try:
        run_stage(
            study, out, list(study.variants), workers=args.workers, scheduler=args.scheduler,
            progress=progress, walls=walls, pending=final_steps * b.steps if has_final else 0,
        )  # fmt: skip
        print("writing the variants' reports ...", file=sys.stderr)
        results = sweep_report.analyse_stage(out, list(study.variants))
        chosen = sweep_report.closest(results, study.closest)
        (out / "closest.txt").write_text("\n".join(chosen) + "\n")
        if has_final:
            final = study.at(study.final_evaluations)
            names = (BASELINE, *chosen)
            for stale in sorted((out / FINAL).glob("*/config.toml")):
                if stale.parent.name not in names:  # chosen at a smaller budget, not now
                    shutil.rmtree(stale.parent)
            run_stage(
                final, out / FINAL, [final.variant(n) for n in names], workers=args.workers,
                scheduler=args.scheduler, progress=progress, walls=walls, earlier=out,
                offset=b.evaluations, desc="final stage",
            )  # fmt: skip
    except BaseException:
        print(f"\nstopped; rerun the same command to resume {out}", file=sys.stderr)
        raise
    finally:
        progress.close()
    (out / "wall_time.txt").write_text(walls.summary())
    write_reports(out, study, results, chosen)
    print(f"done: {out}/report/index.md", file=sys.stderr)
    return 0


def study_of(out: Path) -> Study:
    """The study a sweep directory holds, with the budget it ran at (``sweep.toml``)."""
    if not (out / "sweep.toml").exists() or not (out / BASELINE / "config.toml").exists():
        raise ConfigError(f"{out}: not a sweep directory (no sweep.toml, or no baseline yet)")
    with open(out / "sweep.toml", "rb") as fh:
        saved = tomllib.load(fh)
    study = load_study(out / "study.toml", base=out / BASELINE / "config.toml")
    budget = saved["budget"]
    study = study.with_budget(evaluations=budget["evaluations"], runs=budget["runs"])
    return study.with_final(saved["final"]["evaluations"])


def report(out: Path) -> None:
    """``experiments report DIR`` on a sweep: every variant's report and the study's."""
    study = study_of(out)
    results = sweep_report.analyse_stage(out, list(study.variants))
    chosen_path = out / "closest.txt"
    chosen = chosen_path.read_text().split() if chosen_path.exists() else []
    write_reports(out, study, results, chosen)


def write_reports(out: Path, study: Study, results: dict, chosen: list[str]) -> None:
    """The final stage's variants' reports, then the study's (stage 1's variants have theirs,
    from `analyse_stage`)."""
    final_results = {}
    final_names = [n for n in (BASELINE, *chosen) if (out / FINAL / n / "config.toml").exists()]
    if study.final_evaluations and final_names:
        final = study.at(study.final_evaluations)
        final_results = sweep_report.analyse_stage(
            out / FINAL, [final.variant(n) for n in final_names]
        )
    sweep_report.write(out, study, results, chosen, final_results)
