"""A study file (``STUDY.toml``): a base config, a budget, and named variants of the config.

.. code-block:: toml

    [study]
    name = "paper-sensitivity"
    description = "..."
    base = "base.toml"        # optional: a --config file (relative to the study file)

    [budget]                  # the paper's protocol at a smaller number of evaluations
    arenas = ["medium", "hard"]
    fitnesses = ["curiosity", "discovery", "displacement", "novelty"]
    runs = 11
    evaluations = 1000
    steps = 2000
    seed = 0

    [final]                   # then the baseline and the `closest` variants nearest to the
    evaluations = 2000        # paper's Table 1 at this budget (0 or no table: no final stage)
    closest = 2

    [[variant]]
    name = "baseline"         # required: the defaults (with the base), no overrides
    factor = "baseline"

    [[variant]]
    name = "speed-2"
    factor = "translation speed"
    set = { "robot.max_translation_units" = 2.0 }

A variant's ``set`` overrides config keys by their dotted path (``world.sensors.range_units``,
``fitness.curiosity.epsilon``, ``metrics.visits``); the budget's keys (``run.evaluations``,
``run.steps``, ``run.seed``) belong to the budget and cannot be overridden. Everything is
checked before any run starts, and an error names the variant and the key.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.config import ExperimentConfig, load_config
from observer.summary import Job
from robot_agent.fitness import FITNESSES
from swarm_protocol.config import build, load_toml, to_dict
from swarm_protocol.errors import ConfigError
from world_server.arena import load_arena

BASELINE = "baseline"
TABLES = {"study", "budget", "final", "variant"}
STUDY_KEYS = {"name", "description", "base"}
BUDGET_KEYS = {"arenas", "fitnesses", "runs", "evaluations", "steps", "seed"}
FINAL_KEYS = {"evaluations", "closest"}
VARIANT_KEYS = {"name", "factor", "note", "set"}
BUDGET_OWNED = {"run.evaluations", "run.steps", "run.seed"}
# what only the analysis reads: two variants that differ only here share their runs
ANALYSIS_KEYS = ("cell_sides", "levels", "best_count", "visits")


@dataclass(frozen=True)
class Budget:
    arenas: tuple[str, ...]
    fitnesses: tuple[str, ...]
    runs: int
    evaluations: int
    steps: int
    seed: int

    def experiment(self) -> dict[str, Any]:
        """The ``[experiment]`` table of a variant's replicate directory."""
        return {"arenas": list(self.arenas), "fitnesses": list(self.fitnesses), "runs": self.runs}

    def jobs(self) -> list[Job]:
        return [Job(a, f, k) for a in self.arenas for f in self.fitnesses for k in range(self.runs)]


@dataclass(frozen=True)
class Variant:
    name: str
    factor: str
    note: str
    overrides: dict[str, Any]
    config: ExperimentConfig

    def run_key(self, job: Job) -> str:
        """What decides a run's results: its config without what only the analysis reads and
        without the other fitnesses' tables, its arena, fitness and index. Two variants with
        the same key for a job would compute the same bytes: the study runs it once."""
        data = to_dict(self.config)
        for key in ANALYSIS_KEYS:
            data["metrics"].pop(key, None)
        if self.config.world.mode != "shared":  # in a shared arena every robot counts
            data["fitness"] = {
                k: v
                for k, v in data["fitness"].items()
                if not isinstance(v, dict) or k == job.fitness
            }
        text = json.dumps([data, job.arena, job.fitness, job.run], sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def describe(self) -> str:
        if not self.overrides:
            return "the defaults"
        return ", ".join(f"{k} = {v!r}" for k, v in self.overrides.items())


@dataclass(frozen=True)
class Study:
    name: str
    description: str
    path: Path
    text: str  # the study file as written: copied into the output directory
    budget: Budget
    final_evaluations: int
    closest: int
    variants: tuple[Variant, ...]

    def variant(self, name: str) -> Variant:
        return next(v for v in self.variants if v.name == name)

    def at(self, evaluations: int) -> Study:
        """The same study with another number of evaluations per run (the final stage)."""
        return self.with_budget(evaluations=evaluations)

    def with_budget(self, **changes: int) -> Study:
        """The study with some of its budget's numbers changed (``evaluations``, ``runs``)."""
        budget = Budget(**{**self.budget.__dict__, **changes})
        variants = tuple(
            Variant(v.name, v.factor, v.note, v.overrides,
                    v.config.replace("run", evaluations=budget.evaluations))
            for v in self.variants
        )  # fmt: skip
        return dataclasses.replace(self, budget=budget, variants=variants)

    def with_final(self, evaluations: int) -> Study:
        if evaluations and evaluations < self.budget.evaluations:
            raise ConfigError(
                f"final evaluations {evaluations} is fewer than the budget's "
                f"{self.budget.evaluations}; the final stage continues the study's runs"
            )
        return dataclasses.replace(self, final_evaluations=evaluations)


def _table(data: Any, where: str, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"valid ones are {', '.join(sorted(allowed))}"
        )
    return data


def _int(value: Any, where: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{where}: expected an integer >= {minimum}, got {value!r}")
    return value


def _names(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: expected a non-empty list of names, got {value!r}")
    return tuple(value)


def _override(data: dict[str, Any], dotted: str, value: Any, where: str) -> None:
    """Set `dotted` (``section.sub.key``) in the config tables `data`; an unknown path is an
    error naming it (the key itself is checked when the config is built)."""
    parts = dotted.split(".")
    if len(parts) < 2 or not all(parts):
        raise ConfigError(f"{where}: {dotted!r} is not a dotted config key (section.key)")
    table = data
    for i, part in enumerate(parts[:-1]):
        sub = table.get(part)
        if not isinstance(sub, dict):
            known = sorted(k for k, v in table.items() if isinstance(v, dict))
            raise ConfigError(
                f"{where}: {dotted!r}: no table {'.'.join(parts[: i + 1])!r}; "
                f"tables here are {', '.join(known)}"
            )
        table = sub
    if parts[-1] not in table:
        keys = sorted(k for k, v in table.items() if not isinstance(v, dict))
        raise ConfigError(
            f"{where}: {dotted!r}: unknown key {parts[-1]!r}; valid ones are {', '.join(keys)}"
        )
    table[parts[-1]] = value


def load_study(path: str | Path, *, base: str | Path | None = None) -> Study:
    """Read and check a study file; every error names the table, the variant and the key.

    `base` replaces the file's ``[study] base`` (a sweep directory's copy of the study reads
    its base from its baseline's config.toml: the base with the budget applied)."""
    path = Path(path)
    data = load_toml(path)
    here = str(path)
    _table(data, here, TABLES)
    study = _table(data.get("study", {}), f"{here} [study]", STUDY_KEYS)
    name = study.get("name", path.stem)
    base_path = study.get("base") if base is None else base
    if base_path is not None:
        base_path = (path.parent / base_path).resolve()
    base_cfg, _ = load_config(base_path, extra_sections=("experiment", "meta"))
    base = to_dict(base_cfg)

    raw = _table(data.get("budget", {}), f"{here} [budget]", BUDGET_KEYS)
    where = f"{here} [budget]"
    budget = Budget(
        arenas=_names(raw.get("arenas", ["medium", "hard"]), f"{where} arenas"),
        fitnesses=_names(raw.get("fitnesses", list(FITNESSES)), f"{where} fitnesses"),
        runs=_int(raw.get("runs", 11), f"{where} runs", 1),
        evaluations=_int(raw.get("evaluations", 1000), f"{where} evaluations", 1),
        steps=_int(raw.get("steps", 2000), f"{where} steps", 1),
        seed=_int(raw.get("seed", 0), f"{where} seed", 0),
    )
    unknown = sorted(set(budget.fitnesses) - set(FITNESSES))
    if unknown:
        raise ConfigError(f"{where} fitnesses: unknown {unknown}; known: {sorted(FITNESSES)}")
    for arena in budget.arenas:
        load_arena(arena)  # a bad arena fails now, with its own message
    final = _table(data.get("final", {}), f"{here} [final]", FINAL_KEYS)
    final_evaluations = _int(final.get("evaluations", 0), f"{here} [final] evaluations", 0)
    closest = _int(final.get("closest", 2), f"{here} [final] closest", 0)
    if final_evaluations and final_evaluations < budget.evaluations:
        raise ConfigError(
            f"{here} [final] evaluations: {final_evaluations} is fewer than the budget's "
            f"{budget.evaluations}; the final stage continues the study's runs"
        )

    entries = data.get("variant", [])
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{here}: no [[variant]] tables")
    variants, seen = [], set()
    for i, entry in enumerate(entries):
        label = entry.get("name") if isinstance(entry, dict) else None
        where = f"{here} variant {label!r}" if label else f"{here} [[variant]] #{i + 1}"
        entry = _table(entry, where, VARIANT_KEYS)
        if not isinstance(label, str) or not label:
            raise ConfigError(f"{where}: every variant needs a name")
        if not label.replace("-", "").replace("_", "").replace(".", "").isalnum():
            raise ConfigError(f"{where}: a name is letters, digits, '-', '_' or '.' only")
        if label in seen:
            raise ConfigError(f"{here}: two variants are named {label!r}")
        seen.add(label)
        overrides = entry.get("set", {})
        if not isinstance(overrides, dict):
            raise ConfigError(f"{where} set: expected a table of dotted keys")
        tables = copy.deepcopy(base)
        tables["run"].update(evaluations=budget.evaluations, steps=budget.steps, seed=budget.seed)
        for key, value in overrides.items():
            if key in BUDGET_OWNED:
                raise ConfigError(f"{where}: {key!r} belongs to the [budget], not to a variant")
            if isinstance(value, dict):
                raise ConfigError(f"{where}: {key!r}: set a dotted key, not a table")
            _override(tables, key, value, where)
        try:
            config = build(ExperimentConfig, tables, where=where)
        except ConfigError as exc:
            raise ConfigError(str(exc)) from None
        if label == BASELINE and overrides:
            raise ConfigError(f"{where}: the baseline overrides nothing")
        variants.append(
            Variant(label, str(entry.get("factor", label)), str(entry.get("note", "")),
                    dict(overrides), config)
        )  # fmt: skip
    if BASELINE not in seen:
        raise ConfigError(f"{here}: a study needs a variant named {BASELINE!r} (the defaults)")
    return Study(
        name, str(study.get("description", "")), path, path.read_text(), budget,
        final_evaluations, closest, tuple(variants),
    )  # fmt: skip
