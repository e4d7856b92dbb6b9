"""A sweep's ``DIR/report/``: every variant beside the others and beside the paper's Table 1.

``index.md`` holds one table with a row per variant (p(2) of the best 100 and of all
individuals per arena and fitness, the distance to Table 1, the claims that hold), the
claims variant by variant, a figure of p(2) (all individuals) by variant, and a closing
section drawn from those numbers: which of the paper's conclusions hold in every variant,
which depend on one choice, and which variant brings Table 1 closest. ``variants.csv`` is the
table in long form for pandas. Each variant's own report (``table1.md``, ``claims.md``,
``model.md``, Fig. 3) is in ``DIR/<variant>/report/``.

Distance to Table 1 (fixed before the runs, the same for every variant): the mean absolute
difference between our means and the paper's over Table 1's 48 cells, at the variant's cell
side; and the number of those cells where ours lies within the paper's standard deviation.
"""

from __future__ import annotations

import math
import os
import platform
import shutil
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis import report as single
from analysis.figures import by_variant
from analysis.study import BASELINE, Study, Variant
from observer.summary import write_csv

LEVEL = 2  # the level the table shows; the distance uses every level of Table 1


@dataclass(frozen=True)
class Distance:
    mad: float  # mean absolute difference to the paper's means
    within: int  # cells where |ours - paper| <= the paper's std
    cells: int  # cells compared (48 for the paper's two arenas and four fitnesses)


def distance(summary: list[dict], side: float) -> Distance:
    paper = single.paper_table()
    ours = {
        (r["selection"], r["fitness"], r["arena"], int(r["l"])): float(r["mean"])
        for r in summary
        if float(r["cell"]) == side
    }
    diffs = [(abs(ours[k] - m), abs(ours[k] - m) <= s) for k, (m, s) in paper.items() if k in ours]
    if not diffs:
        return Distance(math.nan, 0, 0)
    return Distance(float(np.mean([d for d, _ in diffs])), sum(w for _, w in diffs), len(diffs))


def analyse_stage(root: Path, variants: list[Variant]) -> dict[str, single.Analysis]:
    """Each variant's numbers and its own report (``<variant>/report/``), one variant at a
    time: a variant's runs are let go once its report is written (a study's runs together
    would not fit in memory at the paper's budget); what the study's report needs stays."""
    out = {}
    for v in variants:
        a = single.write_report(root / v.name)
        a.runs = []
        out[v.name] = a
    return out


def closest(results: dict[str, single.Analysis], count: int) -> list[str]:
    """The `count` variants other than the baseline nearest to Table 1 (ties: study order)."""
    ranked = []
    for i, (name, a) in enumerate(results.items()):
        if name != BASELINE:
            d = distance(a.summary, a.side)
            ranked.append((math.inf if math.isnan(d.mad) else d.mad, i, name))
    return [name for _, _, name in sorted(ranked)[:count]]


def _cell(a: single.Analysis, sel: str, fit: str, arena: str) -> tuple[float, float] | None:
    for r in a.summary:
        key = (r["selection"], r["fitness"], r["arena"], int(r["l"]), float(r["cell"]))
        if key == (sel, fit, arena, LEVEL, a.side):
            return float(r["mean"]), float(r["std"])
    return None


def _rows(study: Study, results: dict[str, single.Analysis], stage: str) -> list[dict]:
    rows = []
    for name, a in results.items():
        v = study.variant(name)
        d = distance(a.summary, a.side)
        row = {
            "stage": stage, "variant": name, "factor": v.factor, "change": v.describe(),
            "evaluations": a.config.run.evaluations, "cell": a.side,
            "distance": round(d.mad, 3), "within_std": d.within, "cells": d.cells,
            "claims_held": sum(c.holds for c in a.claims), "claims": len(a.claims),
        }  # fmt: skip
        for arena in study.budget.arenas:
            for fit in study.budget.fitnesses:
                for sel in ("best100", "all"):
                    m = _cell(a, sel, fit, arena)
                    row[f"{arena}/{fit}/{sel}/mean"] = m[0] if m else math.nan
                    row[f"{arena}/{fit}/{sel}/std"] = m[1] if m else math.nan
        rows.append(row)
    return rows


def _table(study: Study, rows: list[dict]) -> list[str]:
    cols = [(a, f) for a in study.budget.arenas for f in study.budget.fitnesses]
    head = ["variant", "change", *[f"{a} {f}" for a, f in cols],
            "distance", "within std", "claims"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = []
        for a, f in cols:
            b, al = (r[f"{a}/{f}/{s}/mean"] for s in ("best100", "all"))
            bs, als = (r[f"{a}/{f}/{s}/std"] for s in ("best100", "all"))
            cells.append(f"{b:.1f} ({bs:.1f}) / {al:.1f} ({als:.1f})")
        lines.append(
            f"| [{r['variant']}]({_link(r)}) | {r['change']} | "
            + " | ".join(cells)
            + f" | {r['distance']:.2f} | {r['within_std']}/{r['cells']} | "
            f"{r['claims_held']}/{r['claims']} |"
        )
    return lines


def _link(row: dict) -> str:
    base = "../final/" if row["stage"] == "final" else "../"
    return f"{base}{row['variant']}/report/index.md"


def _paper_row(study: Study) -> str:
    paper = single.paper_table()
    cells = []
    for a in study.budget.arenas:
        for f in study.budget.fitnesses:
            b, al = paper.get(("best100", f, a, LEVEL)), paper.get(("all", f, a, LEVEL))
            cells.append(
                f"{b[0]:.1f} ({b[1]:.1f}) / {al[0]:.1f} ({al[1]:.1f})" if b and al else "-"
            )
    return "| *paper* | Table 1 | " + " | ".join(cells) + " | 0 | 48/48 | 11/11 |"


def _claims_matrix(results: dict[str, single.Analysis]) -> list[str]:
    names = list(results)
    head = ["claim", *names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    first = next(iter(results.values()))
    for i, c in enumerate(first.claims):
        marks = ["yes" if results[n].claims[i].holds else "no" for n in names]
        lines.append(f"| {c.claim.text} | " + " | ".join(marks) + " |")
    return lines


def conclusions(study: Study, results: dict[str, single.Analysis]) -> list[str]:
    """The closing section, from the claims' outcomes and the distances alone."""
    names = list(results)
    base = results[BASELINE]
    lines = []
    always, never, depends = [], [], []
    for i, c in enumerate(base.claims):
        held = {n: results[n].claims[i].holds for n in names}
        text = c.claim.text
        if all(held.values()):
            always.append(text)
        elif not any(held.values()):
            never.append(text)
        else:
            flipped = [n for n in names if held[n] != held[BASELINE]]
            factors = sorted({study.variant(n).factor for n in flipped})
            depends.append((text, held[BASELINE], flipped, factors))
    lines += [f"**Hold in every variant ({len(always)} of {len(base.claims)} claims):**", ""]
    lines += [f"- {t}" for t in always] or ["- none"]
    lines += ["", f"**Fail in every variant ({len(never)}):**", ""]
    lines += [f"- {t}" for t in never] or ["- none"]
    lines += ["", f"**Depend on the choices ({len(depends)}):**", ""]
    for text, in_base, flipped, factors in depends:
        how = (
            "holds in the baseline but fails under"
            if in_base
            else "fails in the baseline but holds under"
        )
        one = f"one factor, {factors[0]}" if len(factors) == 1 else f"{len(factors)} factors"
        lines.append(f"- {text}: {how} {', '.join(flipped)} ({one})")
    if not depends:
        lines.append("- none")
    ranked = sorted(
        ((distance(a.summary, a.side), n) for n, a in results.items()), key=lambda x: x[0].mad
    )
    best_d, best = ranked[0]
    base_d = distance(base.summary, base.side)
    lines += [
        "",
        f"**Closest to Table 1:** {best} ({study.variant(best).describe()}), mean absolute "
        f"difference {best_d.mad:.2f} points over {best_d.cells} cells, {best_d.within} within "
        f"the paper's std; the baseline: {base_d.mad:.2f}, {base_d.within} within. Ranked: "
        + ", ".join(f"{n} {d.mad:.2f}" for d, n in ranked)
        + ". The project's defaults stay as they are; this reports the closest variant.",
    ]
    return lines


def write(
    out: Path,
    study: Study,
    results: dict[str, single.Analysis],
    chosen: list[str],
    final: dict[str, single.Analysis],
) -> None:
    folder = out / "report"
    folder.mkdir(exist_ok=True)
    rows = _rows(study, results, "stage 1")
    final_rows = _rows(study, final, "final") if final else []
    write_csv(folder / "variants.csv", rows + final_rows, list((rows + final_rows)[0]))
    figures = []
    for arena in study.budget.arenas:
        name = f"p2-all-{arena}.png"
        by_variant(
            folder / name, arena, list(study.budget.fitnesses),
            {n: _per_run(a, arena) for n, a in results.items()},
            {f: single.paper_table().get(("all", f, arena, LEVEL)) for f in study.budget.fitnesses},
        )  # fmt: skip
        figures.append(name)
    with open(out / "sweep.toml", "rb") as fh:
        meta = tomllib.load(fh).get("meta", {})
    wall = (out / "wall_time.txt").read_text().strip() if (out / "wall_time.txt").exists() else "?"
    b = study.budget
    lines = [
        f"# Sensitivity study: {study.name}",
        "",
        study.description.strip(),
        "",
        *_pilot(study),
        f"- budget: {', '.join(b.arenas)} x {', '.join(b.fitnesses)}; {b.runs} runs x "
        f"{b.evaluations} evaluations x {b.steps} steps, seed {b.seed}; every variant changes "
        f"one factor of the baseline",
        f"- final stage: the baseline and the {study.closest} variants closest to Table 1 at "
        f"{study.final_evaluations} evaluations: {', '.join([BASELINE, *chosen])}"
        if final
        else "- final stage: none",
        f"- command: `{meta.get('command', '?')}`",
        f"- commit: `{meta.get('git_commit', '?')}`, started {meta.get('created', '?')} on "
        f"{meta.get('host', platform.node())} ({os.cpu_count()} cores)",
        *(f"- {change}" for change in meta.get("history", [])),
        f"- wall time: {wall.replace(chr(10), '; ')}",
        "- the study file: [study.toml](../study.toml); every variant's resolved config is "
        "its `config.toml`",
        "",
        "## Every variant",
        "",
        f"p({LEVEL}) in percent of the arena's cells, mean (std) over the runs, best 100 / all "
        "individuals. *distance*: the mean absolute difference to the paper's Table 1 over "
        "its 48 cells (p(2), p(5), p(10)); *within std*: cells where ours lies within the "
        "paper's standard deviation; *claims*: the paper's claims that hold (Mann-Whitney U, "
        "Holm, A12: each variant's claims.md). The table in long form: "
        "[variants.csv](variants.csv).",
        "",
        *_table(study, rows),
        _paper_row(study),
        "",
    ]
    if final_rows:
        lines += [f"### Final stage ({study.final_evaluations} evaluations)", "",
                  *_table(study, final_rows), _paper_row(study), ""]  # fmt: skip
    lines += [
        "## The claims, variant by variant",
        "",
        *_claims_matrix(results),
        "",
    ]
    if final:
        lines += [f"### Final stage ({study.final_evaluations} evaluations)", "",
                  *_claims_matrix(final), ""]  # fmt: skip
    lines += [
        "## p(2) of all individuals, by variant",
        "",
        "Each box: the runs of one variant; the dashed line and band: the paper's mean and "
        "standard deviation.",
        "",
        *[f"![{f}]({f})" for f in figures],
        "",
        "## What the numbers say",
        "",
        f"From stage 1 ({b.evaluations} evaluations a run):",
        "",
        *conclusions(study, results),
        "",
    ]
    if final:
        lines += [f"From the final stage ({study.final_evaluations} evaluations a run):", "",
                  *conclusions(study, final), ""]  # fmt: skip
    lines += [
        "## Variants",
        "",
        "| variant | factor | change | note |",
        "|---|---|---|---|",
        *[f"| {v.name} | {v.factor} | {v.describe()} | {v.note} |" for v in study.variants],
        "",
    ]
    (folder / "index.md").write_text("\n".join(lines))
    print(f"wrote {folder}/index.md")


def _pilot(study: Study) -> list[str]:
    """A paragraph when the sweep ran at another budget than its study file's (a pilot)."""
    written = tomllib.loads(study.text)
    evaluations = written.get("budget", {}).get("evaluations", 1000)
    final = written.get("final", {}).get("evaluations", 0)
    if (evaluations, final) == (study.budget.evaluations, study.final_evaluations):
        return []
    return [
        f"**A pilot.** This sweep ran at {study.budget.evaluations} evaluations a run (final "
        f"stage: {study.final_evaluations or 'none'}), not the study file's {evaluations} "
        f"(final stage: {final or 'none'}). The paper's Table 1 counts 2000 individuals a "
        "run: p(l) of all individuals grows with their number and the best 100 are chosen "
        "among fewer, so the distances to Table 1 here are larger than at the paper's budget "
        "for every variant alike; the comparisons between variants and the claims are what "
        "this budget can say.",
        "",
    ]


def _per_run(a: single.Analysis, arena: str) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for r in a.per_run:
        if (r["selection"], r["arena"], int(r["l"]), float(r["cell"])) == (
            "all",
            arena,
            LEVEL,
            a.side,
        ):
            out.setdefault(r["fitness"], []).append(float(r["p"]))
    return out


PUBLISHED = ("config.toml", "summary.csv", "per_run.csv", "wall_time.txt", "sessions.csv")


def publish(out: Path, dest: Path) -> None:
    """Copy a sweep's results (not its runs) to `dest`, for a repository: the study's report
    as ``dest/index.md`` (its links made to work there), its figures and tables, the study
    file, the wall time, and each variant's report, config and summaries."""
    dest.mkdir(parents=True, exist_ok=True)
    for f in sorted((out / "report").iterdir()):
        if f.name == "index.md":
            (dest / "index.md").write_text(f.read_text().replace("](../", "]("))
        elif f.is_file():
            shutil.copy2(f, dest / f.name)
    for name in ("study.toml", "sweep.toml", "wall_time.txt", "wall_times.csv", "closest.txt",
                 "sessions.csv"):  # fmt: skip
        if (out / name).exists():
            shutil.copy2(out / name, dest / name)
    variants = [p for p in sorted(out.iterdir()) if (p / "config.toml").exists()]
    variants += [p for p in sorted((out / "final").glob("*")) if (p / "config.toml").exists()]
    for v in variants:
        target = dest / v.relative_to(out)
        (target / "report").mkdir(parents=True, exist_ok=True)
        for f in sorted((v / "report").glob("*")):
            if f.is_file():
                shutil.copy2(f, target / "report" / f.name)
        for name in PUBLISHED:
            if (v / name).exists():
                shutil.copy2(v / name, target / name)
    print(f"published {out} in {dest}")
