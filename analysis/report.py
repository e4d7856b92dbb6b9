"""``python -m experiments report DIR``: Table 1 beside the paper's, the paper's claims with
rank tests, what the runs say about the model, and Fig. 3, in ``DIR/report/``. On a sweep's
directory it writes every variant's report and the study's (`analysis.sweep_report`).

DIR is a replicate directory or a swarm's run directory: both hold one run directory per
robot (``<arena>/<fitness>/run-<NN>``) and a ``config.toml``, and their numbers come from the
same function (`observer.summary`). A swarm's robots are runs of one fitness in one arena;
the paper's columns are shown beside ours where the arena and the fitness match.
"""

from __future__ import annotations

import argparse
import csv
import time
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from analysis import stats
from analysis.figures import fitness_curves, visit_maps
from experiments.config import ExperimentConfig, load_config
from experiments.provenance import read_sessions
from observer.metrics import SELECTIONS, goal_stats, mean_std
from observer.summary import (
    RunData,
    coarse_cells,
    discover_jobs,
    load_run,
    run_counts,
    write_summary,
)
from swarm_protocol.errors import ConfigError
from swarm_protocol.files import arena_label

PAPER_FITNESSES = ("curiosity", "discovery", "displacement", "novelty")
EXTRA_TABLES = ("experiment", "swarm", "meta")  # not model tables: a replicate's or a swarm's


@dataclass(frozen=True)
class Claim:
    """One qualitative claim of the paper's section 4, as comparisons of two fitnesses."""

    text: str
    selection: str
    arena: str
    subject: str
    others: tuple[str, ...]
    kind: str  # "greater", "less" or "not_worse" (subject vs each other)
    metric: str = "patrolling"  # or "goal" (fraction of individuals reaching the goal)


CLAIMS = (
    Claim(
        "Best 100, medium arena: Novelty is clearly outperforming the other approaches",
        "best100",
        "medium",
        "novelty",
        ("curiosity", "discovery", "displacement"),
        "greater",
    ),
    Claim(
        "Best 100, hard arena: Curiosity catches up with Novelty",
        "best100",
        "hard",
        "curiosity",
        ("novelty",),
        "not_worse",
    ),
    Claim(
        "Best 100, hard arena: Displacement catches up (to a lesser extent)",
        "best100",
        "hard",
        "displacement",
        ("novelty",),
        "not_worse",
    ),
    Claim(
        "Best 100: Discovery performs poorly (medium arena)",
        "best100",
        "medium",
        "discovery",
        ("curiosity", "displacement", "novelty"),
        "less",
    ),
    Claim(
        "Best 100: Discovery performs poorly (hard arena)",
        "best100",
        "hard",
        "discovery",
        ("curiosity", "displacement", "novelty"),
        "less",
    ),
    Claim(
        "All individuals: the best performing fitness is Curiosity, clearer on the hard arena",
        "all",
        "hard",
        "curiosity",
        ("discovery", "displacement", "novelty"),
        "greater",
    ),
    Claim(
        "All individuals: Curiosity beats Novelty (medium arena)",
        "all",
        "medium",
        "curiosity",
        ("novelty",),
        "greater",
    ),
    Claim(
        "All individuals: Displacement reaches better performances than Novelty (hard)",
        "all",
        "hard",
        "displacement",
        ("novelty",),
        "greater",
    ),
    Claim(
        "All individuals: Displacement reaches better performances than Novelty (medium)",
        "all",
        "medium",
        "displacement",
        ("novelty",),
        "greater",
    ),
    Claim(
        "All individuals: Discovery is almost as good as the others (not worse than Novelty, hard)",
        "all",
        "hard",
        "discovery",
        ("novelty",),
        "not_worse",
    ),
    Claim(
        "Far chambers are more densely visited by Curiosity runs than by Novelty ones "
        "(hard; fraction of individuals reaching the goal)",
        "all",
        "hard",
        "curiosity",
        ("novelty",),
        "greater",
        metric="goal",
    ),
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="write DIR/report/ from a replicate or swarm run directory",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("directory", type=Path)
    p.add_argument(
        "--publish",
        type=Path,
        default=None,
        metavar="DEST",
        help="a sweep: also copy its reports, figures, tables, study file and wall time (not "
        "its runs) to DEST, with links that work there (docs/results/...)",
    )
    p.set_defaults(run=run)


def paper_table() -> dict[tuple, tuple[float, float]]:
    text = resources.files("analysis.data").joinpath("table1.csv").read_text()
    return {
        (r["selection"], r["fitness"], r["arena"], int(r["l"])): (float(r["mean"]), float(r["std"]))
        for r in csv.DictReader(text.splitlines())
    }


@dataclass
class Analysis:
    """What the report computes from one replicate or swarm directory."""

    root: Path
    config: ExperimentConfig
    extras: dict
    jobs: list
    runs: list[RunData]
    per_run: list[dict]
    summary: list[dict]
    claims: list[ClaimResult]

    @property
    def side(self) -> float:
        return self.config.metrics.cell_sides[0]


def analyse(root: Path) -> Analysis:
    """Load a run directory's runs, write its ``per_run.csv`` / ``summary.csv`` /
    ``evaluations.csv``, and check the paper's claims."""
    root = Path(root)
    if not (root / "config.toml").exists():
        raise ConfigError(f"{root}: not a run directory (no config.toml)")
    cfg, extras = load_config(root / "config.toml", extra_sections=EXTRA_TABLES)
    jobs = discover_jobs(root)
    if not jobs:
        raise ConfigError(f"{root}: no runs with results yet")
    specs = extras.get("experiment", {}).get("arenas", [cfg.world.arena])
    arenas_by_label = {arena_label(a): a for a in specs}
    steps = cfg.metrics.visits == "steps"
    runs = [load_run(root, j, arenas_by_label, steps=steps) for j in jobs]
    per_run, summary = write_summary(root, cfg.metrics, runs=runs)
    side = cfg.metrics.cell_sides[0]
    claims = check_claims(per_run, runs, side, cfg.metrics.levels)
    return Analysis(root, cfg, extras, jobs, runs, per_run, summary, claims)


def run(args: argparse.Namespace) -> int:
    root = Path(args.directory)
    if (root / "sweep.toml").exists():  # a study: every variant's report, and the study's
        from analysis import sweep, sweep_report

        sweep.report(root)
        if args.publish is not None:
            sweep_report.publish(root, args.publish)
        return 0
    if getattr(args, "publish", None) is not None:
        raise ConfigError(f"{root}: --publish takes a sweep's directory")
    write_report(root)
    return 0


def write_report(root: Path, analysis: Analysis | None = None) -> Analysis:
    """``root/report/``: table1.md, claims.md, model.md, the figures and index.md."""
    started = time.perf_counter()
    a = analysis or analyse(root)
    cfg, jobs, runs, summary = a.config, a.jobs, a.runs, a.summary
    out = root / "report"
    out.mkdir(exist_ok=True)
    arenas = sorted({j.arena for j in jobs}, key=lambda a: (a != "medium", a))
    fitnesses = [f for f in PAPER_FITNESSES if any(j.fitness == f for j in jobs)]
    fitnesses += sorted({j.fitness for j in jobs} - set(fitnesses))
    (out / "table1.md").write_text(
        table1_md(summary, cfg.metrics.cell_sides, arenas, fitnesses, cfg.metrics.levels)
    )
    side = a.side
    (out / "claims.md").write_text(claims_md(a.claims, side))
    (out / "model.md").write_text(model_md(runs, fitnesses, cfg.metrics))
    figures = []
    level = max(cfg.metrics.levels)
    for arena_name in arenas:
        arena = next(r.arena for r in runs if r.job.arena == arena_name)
        grid = arena.grid(side)
        maps = {sel: {} for sel in SELECTIONS}
        curves = {}
        for fit in fitnesses:
            cell_runs = [r for r in runs if r.job.arena == arena_name and r.job.fitness == fit]
            if not cell_runs:
                continue
            for sel in SELECTIONS:
                maps[sel][fit] = sum(
                    run_counts(r, side, sel, cfg.metrics.best_count, cfg.metrics.visits)
                    for r in cell_runs
                )
            n = min(r.evaluations for r in cell_runs)
            curves[fit] = np.array([r.table["fitness"][:n] for r in cell_runs])
        present = [f for f in fitnesses if f in curves]
        visit_maps(
            out / f"fig3-{arena_name}.png", arena, grid, maps, level=level, fitnesses=present
        )
        fitness_curves(out / f"fitness-{arena_name}.png", arena_name, curves)
        figures += [f"fig3-{arena_name}.png", f"fitness-{arena_name}.png"]
    elapsed = time.perf_counter() - started
    (out / "index.md").write_text(index_md(root, a.extras, jobs, figures, elapsed))
    print(f"wrote {out}/index.md")
    return a


def _fmt(m: float, s: float) -> str:
    return f"{m:.2f} ({s:.2f})"


def table1_md(
    summary: list[dict],
    sides: tuple[float, ...],
    arenas: list[str],
    fitnesses: list[str],
    levels: tuple[int, ...],
) -> str:
    paper = paper_table()
    ours = {(r["selection"], r["fitness"], r["arena"], r["l"], r["cell"]): r for r in summary}
    lines = [
        "# Table 1: patrolling p(l), ours beside the paper's",
        "",
        "p(l): percentage of the arena's cells visited at least l times, mean (std) over "
        "the runs; *paper* is Delarboulas et al. (2010), Table 1; Δ = ours - paper. The "
        "paper does not state its cell size; the first table uses the default side.",
        "",
    ]
    for side in sides:
        lines += [f"## Cell side {side:g}", ""]
        head = ["selection", "fitness", ""] + [f"{a} l={lv}" for a in arenas for lv in levels]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for sel in SELECTIONS:
            for fit in fitnesses:
                cells_o, cells_p, cells_d = [], [], []
                for a in arenas:
                    for lv in levels:
                        o = ours.get((sel, fit, a, lv, side))
                        p = paper.get((sel, fit, a, lv))
                        cells_o.append(_fmt(o["mean"], o["std"]) if o else "-")
                        cells_p.append(_fmt(*p) if p else "-")
                        cells_d.append(f"{o['mean'] - p[0]:+.2f}" if o and p else "-")
                lines.append(f"| {sel} | {fit} | ours | " + " | ".join(cells_o) + " |")
                lines.append("| | | paper | " + " | ".join(cells_p) + " |")
                lines.append("| | | Δ | " + " | ".join(cells_d) + " |")
        lines.append("")
    return "\n".join(lines)


def _values(
    per_run: list[dict], sel: str, fit: str, arena: str, lv: int, side: float
) -> list[float]:
    rows = [
        r
        for r in per_run
        if (r["selection"], r["fitness"], r["arena"], r["l"], r["cell"])
        == (sel, fit, arena, lv, side)
    ]
    return [r["p"] for r in sorted(rows, key=lambda r: r["run"])]


def _goal_values(runs: list[RunData], fit: str, arena: str) -> list[float]:
    return [
        goal_stats(r.table["goal_reached"] > 0).fraction * 100
        for r in runs
        if r.job.fitness == fit and r.job.arena == arena
    ]


@dataclass(frozen=True)
class Comparison:
    """One comparison of a claim: the subject's per-run values against one other fitness's."""

    other: str
    level: int | None  # p(l)'s l; None for the goal metric
    ours: tuple[float, float]  # the two means
    paper: tuple[float, float] | None  # the paper's two means (Table 1), where it has them
    p: float  # two-sided Mann-Whitney U
    p_holm: float  # Holm-adjusted over the claim's comparisons
    a12: float  # Vargha-Delaney, subject vs other
    holds: bool


@dataclass(frozen=True)
class ClaimResult:
    claim: Claim
    comparisons: tuple[Comparison, ...]

    @property
    def holds(self) -> bool:
        """A claim holds when every one of its comparisons does."""
        return bool(self.comparisons) and all(c.holds for c in self.comparisons)


def check_claims(
    per_run: list[dict], runs: list[RunData], side: float, levels: tuple[int, ...]
) -> list[ClaimResult]:
    """Each of the paper's claims, tested comparison by comparison (`analysis.stats`)."""
    paper = paper_table()
    results = []
    for claim in CLAIMS:
        raw = []
        for other in claim.others:
            for lv in levels if claim.metric == "patrolling" else (None,):
                if claim.metric == "goal":
                    a = _goal_values(runs, claim.subject, claim.arena)
                    b = _goal_values(runs, other, claim.arena)
                    pa = pb = None
                else:
                    a = _values(per_run, claim.selection, claim.subject, claim.arena, lv, side)
                    b = _values(per_run, claim.selection, other, claim.arena, lv, side)
                    pa = paper.get((claim.selection, claim.subject, claim.arena, lv))
                    pb = paper.get((claim.selection, other, claim.arena, lv))
                if a and b:
                    raw.append((other, lv, a, b, pa, pb, stats.mann_whitney(a, b)))
        adjusted = stats.holm([r[-1] for r in raw])
        comparisons = []
        for (other, lv, a, b, pa, pb, p), ph in zip(raw, adjusted, strict=True):
            effect = stats.a12(a, b)
            means = (float(np.mean(a)), float(np.mean(b)))
            paper_means = (pa[0], pb[0]) if pa and pb else None
            ok = stats.holds(claim.kind, ph, effect)
            comparisons.append(Comparison(other, lv, means, paper_means, p, ph, effect, ok))
        results.append(ClaimResult(claim, tuple(comparisons)))
    return results


def claims_md(results: list[ClaimResult], side: float) -> str:
    lines = [
        "# The paper's claims, checked one by one",
        "",
        "Each of section 4's qualitative claims, split into comparisons of two fitnesses over "
        "the runs: the two-sided Mann-Whitney U test (p), Holm's correction over the "
        "comparisons of the claim (p Holm), and the Vargha-Delaney effect size A12 (the "
        "chance that a run of the subject beats a run of the other; 0.5: no effect). "
        "*greater* / *less* hold when p Holm < 0.05 and A12 is on the claimed side of 0.5; "
        f"*not worse* holds when the subject is not significantly lower and A12 >= "
        f"{stats.NOT_WORSE_A12} (a small effect the wrong way at most). A claim holds when "
        f"all its comparisons do. Patrolling at cell side {side:g}.",
        "",
        "| claim | comparison | l | ours (mean) | paper (mean) | p | p Holm | A12 | holds |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    sign = {"greater": ">", "less": "<", "not_worse": ">="}
    for r in results:
        for c in r.comparisons:
            ours = f"{c.ours[0]:.2f} vs {c.ours[1]:.2f}"
            pap = f"{c.paper[0]:.2f} vs {c.paper[1]:.2f}" if c.paper else "-"
            lines.append(
                f"| {r.claim.text} | {r.claim.subject} {sign[r.claim.kind]} {c.other} | "
                f"{c.level if c.level is not None else 'goal %'} | {ours} | {pap} | "
                f"{c.p:.3g} | {c.p_holm:.3g} | {c.a12:.2f} | {'yes' if c.holds else 'no'} |"
            )
    comparisons = [c for r in results for c in r.comparisons]
    lines += [
        "",
        f"{sum(r.holds for r in results)} of {len(results)} claims hold "
        f"({sum(c.holds for c in comparisons)} of {len(comparisons)} comparisons).",
        "",
        "| claim | holds |",
        "|---|---|",
        *[f"| {r.claim.text} | {'yes' if r.holds else 'no'} |" for r in results],
        "",
    ]
    return "\n".join(lines)


def model_md(runs: list[RunData], fitnesses: list[str], metrics) -> str:
    side = metrics.cell_sides[0]
    lines = [
        "# What the runs say about the model",
        "",
        "To judge a mismatch with the paper: how many sensori-motor states the robots "
        "make (the paper expects a few hundred), how much of the arena one good "
        "individual covers, how far robots travel, how often the ES restarts, and how "
        "often the goal chamber is reached. Means (std) over runs.",
        "",
        "| arena | fitness | sms / evaluation (first 100, last 100) | best individual's "
        f"coverage % (side {side:g}) | path / evaluation | restarts / run | accepted % | "
        "reach goal % | first reach (median eval) |",
        "|" + "---|" * 9,
    ]
    for a in sorted({r.job.arena for r in runs}, key=lambda a: (a != "medium", a)):
        grid = next(r.arena for r in runs if r.job.arena == a).grid(side)
        inside = grid.inside.ravel()
        for f in fitnesses:
            rs = [r for r in runs if r.job.arena == a and r.job.fitness == f]
            if not rs:
                continue
            sms = [r.table["sms_count"] for r in rs]
            if sms[0][0] >= 0:
                first = mean_std([float(np.mean(s[:100])) for s in sms])
                last = mean_std([float(np.mean(s[-100:])) for s in sms])
                sms_txt = f"{first[0]:.0f}, {last[0]:.0f}"
            else:
                sms_txt = "-"
            cover = []
            for r in rs:
                best = int(np.argmax(r.table["fitness"]))
                cells = coarse_cells(r, side)[best]
                cover.append(100.0 * inside[cells].sum() / inside.sum())
            path = mean_std([float(np.mean(r.table["path_units"])) for r in rs])
            restarts = mean_std([float(r.table["restarts"][-1]) for r in rs])
            accepted = mean_std([100.0 * float(np.mean(r.table["accepted"])) for r in rs])
            goals = [goal_stats(r.table["goal_reached"] > 0) for r in rs]
            reach = mean_std([100.0 * g.fraction for g in goals])
            firsts = [g.first_evaluation for g in goals if g.first_evaluation is not None]
            first_txt = (
                f"{int(np.median(firsts))} ({len(firsts)}/{len(rs)} runs)"
                if firsts
                else f"never (0/{len(rs)})"
            )
            lines.append(
                f"| {a} | {f} | {sms_txt} | {_fmt(*mean_std(cover))} | "
                f"{_fmt(*path)} | {_fmt(*restarts)} | {_fmt(*accepted)} | "
                f"{_fmt(*reach)} | {first_txt} |"
            )
    return "\n".join(lines) + "\n"


def _sessions_lines(root: Path) -> list[str]:
    sessions = read_sessions(root)
    if len(sessions) < 2:
        return []
    lines = [f"- written in {len(sessions)} sessions (stopped and resumed; sessions.csv):"]
    lines += [
        f"  - {s['started_utc']}, commit `{s['git_commit'][:12]}` on {s['host']}"
        + (" (resumed)" if s["resumed"] == "True" else "")
        for s in sessions
    ]
    return lines


def _what(jobs: list, extras: dict, model: dict) -> str:
    exp, swarm = extras.get("experiment"), extras.get("swarm")
    if swarm is not None:
        per = swarm.get("robots_per_agent", 1)
        return (
            f"a swarm of {len(jobs)} robots ({swarm.get('agents', '?')} agents x {per}), "
            f"{', '.join(sorted({j.arena for j in jobs}))} arena ({model['world']['mode']}), "
            f"{swarm.get('fitness', '?')}, {swarm.get('clock', '?')} clock"
        )
    exp = exp or {}
    return (
        f"{len(jobs)} runs ({', '.join(exp.get('arenas', []))} x "
        f"{', '.join(exp.get('fitnesses', []))} x {exp.get('runs', '?')} runs)"
    )


def _recordings_lines(root: Path) -> list[str]:
    """The run's Rerun recordings (the swarm's, or one per run of ``replicate --record``),
    linked from the report directory, with how to open them."""
    found = sorted(root.glob("recording*.rrd")) + sorted(root.glob("*/*/run-*/recording*.rrd"))
    if not found:
        return []
    lines = [
        "## Recordings",
        "",
        f"{len(found)} Rerun recording(s); open one with `rerun FILE` (the layout opens ready:"
        " the arena, the series of every robot, the events):",
        "",
    ]
    lines += [f"- [{p.relative_to(root)}](../{p.relative_to(root)})" for p in found[:200]]
    if len(found) > 200:
        lines.append(f"- ... and {len(found) - 200} more under {root}")
    return [*lines, ""]


def index_md(root: Path, extras: dict, jobs: list, figures: list[str], elapsed: float) -> str:
    meta = extras.get("meta", {})
    wall = (
        (root / "wall_time.txt").read_text().strip()
        if (root / "wall_time.txt").exists()
        else "unknown (still running, or run elsewhere)"
    )
    with open(root / "config.toml", "rb") as fh:
        model = {k: v for k, v in tomllib.load(fh).items() if k not in EXTRA_TABLES}
    lines = [
        "# Replication report" if "swarm" not in extras else "# Swarm run report",
        "",
        f"- runs: {_what(jobs, extras, model)}",
        f"- command: `{meta.get('command', '?')}`",
        f"- commit: `{meta.get('git_commit', '?')}`, created {meta.get('created', '?')}",
        *(f"- {change}" for change in meta.get("history", [])),
        f"- wall time of the runs: {wall}; this report: {elapsed:.0f} s",
        *_sessions_lines(root),
        f"- run budget: {model['run']['evaluations']} evaluations x "
        f"{model['run']['steps']} steps, protocol {model['run']['protocol']}, "
        f"seed {model['run']['seed']}",
        "",
        "## Contents",
        "",
        "- [table1.md](table1.md): Table 1 beside the paper's, for each cell side",
        "- [claims.md](claims.md): the paper's claims with Mann-Whitney U tests",
        "- [model.md](model.md): sms counts, coverage, paths, restarts, goal",
        *[f"- [{f}]({f})" for f in figures],
        "",
        *_recordings_lines(root),
        "## Figures",
        "",
        *[f"![{f}]({f})" for f in figures],
        "",
        "The full resolved config is `config.toml` in the run directory.",
        "",
    ]
    return "\n".join(lines)
