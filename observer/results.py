"""Result files of one run (one robot's history), written as the run goes and resumable.

A run directory holds:

- ``evaluations.csv``: one row per evaluation (`COLUMNS`), appended and flushed at each
  evaluation's end, loadable with ``pandas.read_csv``. ``tick`` is the robot's age in steps at
  the end of the evaluation in an in-process run, the world's tick in a swarm;
- ``visits.bin`` / ``visits.idx``: the fine-grid cells (`world_server.trace`) each evaluation
  entered, as little-endian uint16 ids, and how many per evaluation (uint32);
- ``state-<n>.bin``: the robot's checkpoint after its last completed evaluation, the n-th.
  Each is written to a temporary file, renamed to its own new name (atomic), and only then
  is the one before it removed, so a reader always finds a whole checkpoint. Renaming to a
  new name, not over ``state.bin``: ext4 flushes a file renamed over another to disk
  (``auto_da_alloc``), which took 11-13 ms for the 44 checkpoints of one evaluation of the
  paper protocol against 2.5-3 ms this way, measured on this project's machine (about 20 s
  of a worker's 20 minutes). A ``state.bin`` of an older run directory is still read.

The checkpoint is the authority: on resume the other files are cut back to the evaluations it
covers, so a crash loses at most the evaluation in flight and never leaves a torn row.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm_protocol.files import write_atomic

_MAGIC = b"CSW1"
COLUMNS = (
    "evaluation",
    "fitness",
    "parent_fitness",
    "sigma",
    "outcome",
    "accepted",
    "restarted",
    "restarts",
    "sms_count",
    "end_x",
    "end_y",
    "goal_reached",
    "goal_distance",
    "path_units",
    "cells_visited",
    "tick",
)


def evaluation_row(report: Any, trace: Any, *, cells_visited: int, tick: int) -> dict:
    """One row of evaluations.csv from an agent's `EvalReport` and the world's trace of the
    same evaluation (a `world_server.trace.Trace` or a `TraceMessage`: same fields)."""
    return {
        "evaluation": report.evaluation,
        "fitness": report.fitness,
        "parent_fitness": report.parent_fitness,
        "sigma": report.sigma,
        "outcome": report.outcome,
        "accepted": report.outcome == "accepted",
        "restarted": report.restarted,
        "restarts": report.restarts,
        "sms_count": report.sms_count,
        "end_x": trace.end_xy[0],
        "end_y": trace.end_xy[1],
        "goal_reached": trace.goal_reached,
        "goal_distance": trace.goal_distance_units,
        "path_units": trace.path_units,
        "cells_visited": cells_visited,
        "tick": tick,
    }


def format_row(values: dict, columns: Sequence[str] = COLUMNS) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(values[c]) for c in columns])
    return buf.getvalue()


def _cell(v: object) -> object:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, bool | np.bool_):
        return int(v)
    return v


def truncate_csv(path: Path, rows: int, header: str) -> None:
    """Keep the header and the first `rows` complete data rows (a torn last line goes)."""
    if not path.exists():
        path.write_text(header)
        return
    data = path.read_bytes()
    lines = data.split(b"\n")
    complete = lines[:-1] if not data.endswith(b"\n") or lines[-1] == b"" else lines
    complete = [ln for ln in complete if ln]
    keep = complete[: 1 + rows]
    if not keep or keep[0].decode() + "\n" != header:
        keep = [header.rstrip("\n").encode(), *complete[1 : 1 + rows]]
    path.write_bytes(b"\n".join(keep) + b"\n")


@dataclass
class RunFiles:
    """The files of one run directory."""

    directory: Path

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        self.csv = self.directory / "evaluations.csv"
        self.visits = self.directory / "visits.bin"
        self.index = self.directory / "visits.idx"
        self.legacy_state = self.directory / "state.bin"
        self._written: list[Path] | None = None  # checkpoint files on disk, once listed
        self._csv_fh = None
        self._visits_fh = None
        self._index_fh = None

    def resume(self) -> tuple[int, bytes | None]:
        """Open for appending after the last checkpoint; returns (evaluations done, state)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        done, state = self.read_checkpoint()
        header = ",".join(COLUMNS) + "\n"
        truncate_csv(self.csv, done, header)
        counts = self._read_index()[:done]
        with open(self.index, "wb") as fh:
            fh.write(counts.astype("<u4").tobytes())
        keep = int(counts.sum()) * 2
        with open(self.visits, "ab") as fh:
            fh.truncate(keep)
        self._csv_fh = open(self.csv, "a", newline="")  # noqa: SIM115 - closed in close()
        self._visits_fh = open(self.visits, "ab")  # noqa: SIM115
        self._index_fh = open(self.index, "ab")  # noqa: SIM115
        return done, state

    def _checkpoints(self) -> list[Path]:
        """The checkpoint files present, oldest first (an older layout's state.bin first)."""
        numbered = []
        for path in self.directory.glob("state-*.bin"):
            number = path.name[len("state-") : -len(".bin")]
            if number.isdigit():
                numbered.append((int(number), path))
        legacy = [self.legacy_state] if self.legacy_state.exists() else []
        return legacy + [path for _, path in sorted(numbered)]

    @property
    def state(self) -> Path | None:
        """The newest checkpoint file, or None."""
        found = self._checkpoints()
        return found[-1] if found else None

    def read_checkpoint(self) -> tuple[int, bytes | None]:
        """(evaluations the checkpoint covers, the state), or (0, None) without one."""
        path = self.state
        if path is None:
            return 0, None
        raw = path.read_bytes()
        if len(raw) < 12 or raw[:4] != _MAGIC:
            raise ValueError(f"{path}: not a curiosity-swarm checkpoint")
        return int.from_bytes(raw[4:12], "little"), raw[12:]

    def append(self, row: dict, fine_cells: np.ndarray) -> None:
        """One evaluation: its CSV row and its visited cells, flushed."""
        self._visits_fh.write(np.asarray(fine_cells, dtype="<u2").tobytes())
        self._visits_fh.flush()
        self._index_fh.write(np.array([len(fine_cells)], dtype="<u4").tobytes())
        self._index_fh.flush()
        self._csv_fh.write(format_row(row))
        self._csv_fh.flush()

    def checkpoint(self, evaluations: int, state: bytes) -> None:
        """Record that `evaluations` are complete, with the state to resume from."""
        if self._written is None:  # listed once: later checkpoints know what they replace
            self._written = self._checkpoints()
        new = self.directory / f"state-{evaluations}.bin"
        write_atomic(new, _MAGIC + evaluations.to_bytes(8, "little") + state)
        for path in self._written:
            if path != new:
                path.unlink(missing_ok=True)
        self._written = [new]

    def close(self) -> None:
        for fh in (self._csv_fh, self._visits_fh, self._index_fh):
            if fh is not None:
                fh.close()
        self._csv_fh = self._visits_fh = self._index_fh = None

    def _read_index(self) -> np.ndarray:
        if not self.index.exists():
            return np.zeros(0, dtype=np.uint32)
        raw = self.index.read_bytes()
        return np.frombuffer(raw[: len(raw) // 4 * 4], dtype="<u4")

    # -- reading -----------------------------------------------------------------------------
    def read_table(self) -> dict[str, np.ndarray]:
        """evaluations.csv as columns of numpy arrays (no pandas needed)."""
        with open(self.csv, newline="") as fh:
            rows = list(csv.DictReader(fh))
        out = {}
        for c in COLUMNS:
            vals = [r[c] for r in rows]
            if c == "outcome":
                out[c] = np.array(vals)
            else:
                out[c] = np.array([float(v) if v != "" else np.nan for v in vals])
        return out

    def read_visits(self) -> list[np.ndarray]:
        counts = self._read_index()
        ids = np.frombuffer(self.visits.read_bytes()[: int(counts.sum()) * 2], dtype="<u2")
        return np.split(ids, np.cumsum(counts)[:-1]) if len(counts) else []


SWARM_COLUMNS = ("robot_id", *COLUMNS)


class SwarmResults:
    """The observer's files: ``evaluations.csv`` (one row per robot and evaluation, with a
    ``robot_id`` column) and ``visits/robot-<id>.{bin,idx}``. Opening an existing directory
    resumes it: a torn last line is dropped and visits are cut back to the rows kept."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.csv = self.directory / "evaluations.csv"
        self.visits_dir = self.directory / "visits"
        self.visits_dir.mkdir(parents=True, exist_ok=True)
        header = ",".join(SWARM_COLUMNS) + "\n"
        rows = self._complete_rows()
        truncate_csv(self.csv, len(rows), header)
        self.written: set[tuple[int, int]] = set()
        per_robot: dict[int, int] = {}
        for r in rows:
            rid, ev = int(r["robot_id"]), int(r["evaluation"])
            self.written.add((rid, ev))
            per_robot[rid] = per_robot.get(rid, 0) + 1
        for path in self.visits_dir.glob("robot-*.idx"):
            rid = int(path.stem.split("-")[1])
            keep = per_robot.get(rid, 0)
            counts = np.frombuffer(path.read_bytes()[: keep * 4], dtype="<u4")
            path.write_bytes(counts.tobytes())
            with open(path.with_suffix(".bin"), "ab") as fh:
                fh.truncate(int(counts.sum()) * 2)
        self._csv_fh = open(self.csv, "a", newline="")  # noqa: SIM115 - closed in close()

    def _complete_rows(self) -> list[dict]:
        if not self.csv.exists():
            return []
        data = self.csv.read_text()
        lines = data.split("\n")
        if not data.endswith("\n"):
            lines = lines[:-1]  # torn last line
        text = "\n".join(ln for ln in lines if ln) + "\n"
        return [
            r
            for r in csv.DictReader(io.StringIO(text))
            if r.get("robot_id") not in (None, "") and r.get("tick") not in (None, "")
        ]

    def append(self, row: dict, fine_cells: np.ndarray) -> None:
        rid = int(row["robot_id"])
        base = self.visits_dir / f"robot-{rid}"
        with open(base.with_suffix(".bin"), "ab") as fh:
            fh.write(np.asarray(fine_cells, dtype="<u2").tobytes())
        with open(base.with_suffix(".idx"), "ab") as fh:
            fh.write(np.array([len(fine_cells)], dtype="<u4").tobytes())
        self._csv_fh.write(format_row(row, SWARM_COLUMNS))
        self._csv_fh.flush()
        self.written.add((rid, int(row["evaluation"])))

    def visits(self, robot_id: int) -> list[np.ndarray]:
        base = self.visits_dir / f"robot-{robot_id}"
        idx = base.with_suffix(".idx")
        if not idx.exists():
            return []
        # whole numbers only: a write cut short by a full disk can leave part of one (the
        # cells are written before their count, so every count's cells are there)
        raw = idx.read_bytes()
        counts = np.frombuffer(raw[: len(raw) // 4 * 4], dtype="<u4")
        raw = base.with_suffix(".bin").read_bytes()
        ids = np.frombuffer(raw[: len(raw) // 2 * 2], dtype="<u2")
        return np.split(ids[: int(counts.sum())], np.cumsum(counts)[:-1]) if len(counts) else []

    def rows(self) -> list[dict]:
        self._csv_fh.flush()
        return self._complete_rows()

    def close(self) -> None:
        self._csv_fh.close()
