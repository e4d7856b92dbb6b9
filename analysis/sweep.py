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
  the whole study, with the time left. A different study in the same DIR is refused.
- At the end ``DIR/report/`` is written (`analysis.sweep_report`), and each variant's own
  report in ``DIR/<variant>/report/``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
import tomllib
from pathlib import Path

import tomli_w

from analysis import sweep_report
from analysis.study import BASELINE, Study, Variant, load_study
from experiments.provenance import meta_table, record_session
from experiments.replicate import prepare_directory, tasks_of
from experiments.tasks import Progress, execute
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


def prepare(out: Path, study: Study, *, force: bool) -> bool:
    """Create or check DIR; True when resuming the same study."""
    path = out / "sweep.toml"
    new = study_table(study)
    new["budget"] = {k: list(v) if isinstance(v, tuple) else v for k, v in new["budget"].items()}
    if path.exists():
        with open(path, "rb") as fh:
            old = tomllib.load(fh)
        old.pop("meta", None)
        if old == new:
            return True
        if not force:
            diff = sorted(k for k in new if old.get(k) != new.get(k))
            raise ConfigError(
                f"{out} holds a different study ({', '.join(diff)} differ); choose another "
                f"--out, or --force to overwrite it"
            )
        shutil.rmtree(out)
    elif out.exists() and any(out.iterdir()) and not force:
        raise ConfigError(
            f"{out} exists and is not a sweep directory; use --force or another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    (out / "study.toml").write_text(study.text)
    meta = meta_table(study.budget.seed, study.budget.runs)
    path.write_text(tomli_w.dumps({**new, "meta": meta}))
    return False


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
    resumed, it continues exactly as the same run would have without stopping."""
    dst, src = job.directory(directory), job.directory(earlier)
    if dst.exists() or not src.exists():
        return
    tmp = dst.with_name(dst.name + ".seeding")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src.resolve(), tmp, ignore=shutil.ignore_patterns("*.tmp", "recording*"))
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


def run_stage(
    study: Study, root: Path, variants: list[Variant], *, workers: int, scheduler: str | None,
    progress: Progress, earlier: Path | None = None, offset: int = 0, pending: int = 0,
    desc: str = "study",
) -> float:  # fmt: skip
    """Run every variant of a stage to its end, then write each one's summary; the wall
    time."""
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
    execute(tasks, workers=workers, scheduler=scheduler, progress=progress)
    wall = time.perf_counter() - started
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
    return wall


def run(args: argparse.Namespace) -> int:
    study = resolve(args)
    out = args.out or Path("runs") / time.strftime(f"sweep-{study.name}-%Y%m%d-%H%M%S")
    resumed = prepare(out, study, force=args.force)
    record_session(out, resumed)
    print(f"{'resuming' if resumed else 'writing'} {out}: study {study.name!r}", file=sys.stderr)
    walls = {}
    b = study.budget
    has_final = study.final_evaluations > b.evaluations
    # until the final stage's variants are chosen, its size is an estimate: no shared runs
    final_steps = (1 + study.closest) * len(b.jobs()) * (study.final_evaluations - b.evaluations)
    progress = Progress(desc="study")
    try:
        walls["stage 1"] = run_stage(
            study, out, list(study.variants), workers=args.workers, scheduler=args.scheduler,
            progress=progress, pending=final_steps * b.steps if has_final else 0,
            desc="stage 1",
        )  # fmt: skip
        print("writing the variants' reports ...", file=sys.stderr)
        results = sweep_report.analyse_stage(out, list(study.variants))
        chosen = sweep_report.closest(results, study.closest)
        (out / "closest.txt").write_text("\n".join(chosen) + "\n")
        final_variants = []
        if has_final:
            final = study.at(study.final_evaluations)
            final_variants = [final.variant(n) for n in (BASELINE, *chosen)]
            walls["final stage"] = run_stage(
                final, out / FINAL, final_variants, workers=args.workers,
                scheduler=args.scheduler, progress=progress, earlier=out,
                offset=b.evaluations, desc="final stage",
            )  # fmt: skip
    except BaseException:
        print(f"\nstopped; rerun the same command to resume {out}", file=sys.stderr)
        raise
    finally:
        progress.close()
    (out / "wall_time.txt").write_text(
        "".join(f"{k}: {v:.1f} s\n" for k, v in walls.items())
        + f"in this session, with {args.workers} local worker process(es)"
        + (f" on the Dask cluster at {args.scheduler}" if args.scheduler else "")
        + "\n"
    )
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
