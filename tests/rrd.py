"""Reading Rerun recordings back in tests (rerun.chunk.RrdReader: no viewer, no extra deps)."""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

ROOT = Path(__file__).resolve().parents[1]


def readme_entities() -> dict[str, set[str]]:
    """The README's table of a recording's entities: path pattern -> archetypes."""
    text = (ROOT / "README.md").read_text()
    table = text.split("<!-- recording-entities -->")[1].split("<!-- /recording-entities -->")[0]
    out = {}
    for line in table.strip().splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        out[cells[0].strip("`")] = {a.strip() for a in cells[1].split(",")}
    return out


def matches(pattern: str, entity: str) -> bool:
    """Whether `entity` is an instance of a README pattern (``<robot>``: a robot id)."""
    regex = re.escape(pattern).replace(re.escape("<robot>"), r"\d+")
    return re.fullmatch(regex, entity) is not None


def check_entities(found: dict[str, set[str]]) -> None:
    """Every entity found is one the README lists, with the archetypes it lists."""
    listed = readme_entities()
    for entity, kinds in found.items():
        pattern = [p for p in listed if matches(p, entity)]
        assert pattern, f"{entity} is not in the README's list"
        assert kinds == listed[pattern[0]], (entity, kinds, listed[pattern[0]])


def archetypes(path: Path) -> dict[str, set[str]]:
    """Entity path (without the leading /) -> the archetypes logged there."""
    out: dict[str, set[str]] = defaultdict(set)
    for chunk in RrdReader(path).stream():
        names = chunk.to_record_batch().schema.names
        out[chunk.entity_path.lstrip("/")].update(n.split(":")[0] for n in names if ":" in n)
    out.pop("__properties", None)
    return dict(out)


def rows(path: Path, entity: str, column: str, *, static: bool = False) -> list:
    """Every logged row of `entity`'s ``Archetype:field`` column, in the file's order (with the
    ``tick`` of each row under the key ``tick`` when asked as column "tick")."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.lstrip("/") != entity or chunk.is_static != static:
            continue
        batch = chunk.to_record_batch()
        if column in batch.schema.names:
            out.extend(batch.column(column).to_pylist())
    return out


def views(path: Path) -> list[dict]:
    """The default blueprint's views: class, name and origin of each."""
    reader = RrdReader(path)
    found = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if "ViewBlueprint:class_identifier" not in batch.schema.names:
                continue
            one = {
                "class": batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0],
                "name": batch.column("ViewBlueprint:display_name").to_pylist()[0][0],
                "origin": batch.column("ViewBlueprint:space_origin").to_pylist()[0][0],
            }
            found.append(one)
    return found


def column_shares(path: Path) -> list[list[float]]:
    reader = RrdReader(path)
    shares = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if "ContainerBlueprint:col_shares" in batch.schema.names:
                shares.extend(batch.column("ContainerBlueprint:col_shares").to_pylist())
    return [s for s in shares if s]


def points(path: Path, entity: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each logged Points2D batch of `entity` in ``tick`` order: (positions (n, 2), class ids
    (n,), empty when the batch has none)."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.lstrip("/") != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Points2D:positions" not in batch.schema.names:
            continue
        pos = batch.column("Points2D:positions").to_pylist()
        names = batch.schema.names
        ids = (
            batch.column("Points2D:class_ids").to_pylist() if "Points2D:class_ids" in names else []
        )
        ids = ids or [None] * len(pos)
        ticks = batch.column("tick").to_pylist() if "tick" in names else [0] * len(pos)
        for t, p, c in zip(ticks, pos, ids, strict=True):
            if p is None:
                continue
            xy = np.array(p, float).reshape(-1, 2)
            out.append((t, xy, np.array(c or [], dtype=np.int64)))
    out.sort(key=lambda row: row[0])
    return [(xy, c) for _, xy, c in out]
