"""Result files of one robot's run, written as the run goes and resumable, by either shell.

A run directory, ``<root>/<arena>/<fitness>/run-<NN>`` (`swarm_protocol.files.run_directory`:
robot k of a swarm is run k of an in-process experiment), holds:

- ``evaluations.csv``: one row per evaluation (`COLUMNS`), appended and flushed at each
  evaluation's end, loadable with ``pandas.read_csv``. ``tick`` is the robot's age in steps at
  the end of the evaluation in an in-process run, the world's clock in a swarm (the same in
  an uninterrupted lockstep run: the world ticks once per step from the start);
- ``visits.bin`` / ``visits.idx``: the fine-grid cells (`world_server.trace`) each evaluation
  entered, as little-endian uint16 ids, and how many per evaluation (uint32);
  ``visits.steps``: beside each of those cells, the steps spent in it (uint16);
- ``state-a.bin`` / ``state-b.bin``: the robot's checkpoint, the newer whole one of the two
  (`swarm_protocol.files.Checkpoints`), written by the in-process runner, or in a swarm by
  the robot's agent (in a directory of the same layout on the agent's host).

`RunTable` is the table and the visits (the observer's part in a swarm), `RunFiles` the table
with the checkpoints (the in-process runner's, where the checkpoint is the authority: on
resume the table is cut back to the evaluations it covers, so a crash loses at most the
evaluation in flight and never leaves a torn row). Writes go cells first, then their count,
then the row, so whatever a crash cuts short, every row read back has its visits.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm_protocol.files import Checkpoints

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
    """One CSV line; a text cell is quoted only if it needs it (the csv module's rule). The
    common cells (Python floats, ints, bools, plain text) are written by their exact type,
    without `_cell`'s checks: a row is written per robot at every evaluation end."""
    out = []
    for c in columns:
        v = values[c]
        t = type(v)
        if t is float:
            out.append("" if v != v else repr(v))
        elif t is int:
            out.append(str(v))
        elif t is bool:
            out.append("1" if v else "0")
        elif t is str and "," not in v and '"' not in v and "\n" not in v:
            out.append(v)
        else:  # anything else, or text that needs quoting
            return _format_cells([_cell(values[c]) for c in columns])
    return ",".join(out) + "\n"


def _format_cells(cells: list) -> str:
    if any(isinstance(c, str) and ("," in c or '"' in c or "\n" in c) for c in cells):
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(cells)
        return buf.getvalue()
    return ",".join(map(str, cells)) + "\n"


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


class RunTable:
    """``evaluations.csv`` and the visits of one run directory."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.csv = self.directory / "evaluations.csv"
        self.visits = self.directory / "visits.bin"
        self.index = self.directory / "visits.idx"
        self.steps = self.directory / "visits.steps"
        self.rows = 0
        self._csv_fh = None
        self._visits_fh = None
        self._steps_fh = None
        self._index_fh = None

    def open(self, rows: int | None = None) -> int:
        """Open for appending after the first `rows` evaluations (every whole one if None,
        a torn last row or visit dropped); returns how many are kept."""
        self.directory.mkdir(parents=True, exist_ok=True)
        counts = self._read_index()
        whole = int(np.searchsorted(np.cumsum(counts), self._cells_on_disk(), side="right"))
        keep = min(self._complete_rows(), len(counts), whole) if rows is None else rows
        truncate_csv(self.csv, keep, ",".join(COLUMNS) + "\n")
        counts = counts[:keep]
        with open(self.index, "wb") as fh:
            fh.write(counts.astype("<u4").tobytes())
        for path in (self.visits, self.steps):
            with open(path, "ab") as fh:
                fh.truncate(int(counts.sum()) * 2)
        self._csv_fh = open(self.csv, "a", newline="")  # noqa: SIM115 - closed in close()
        self._visits_fh = open(self.visits, "ab")  # noqa: SIM115
        self._steps_fh = open(self.steps, "ab")  # noqa: SIM115
        self._index_fh = open(self.index, "ab")  # noqa: SIM115
        self.rows = min(keep, self._complete_rows())
        return self.rows

    def append(self, row: dict, fine_cells: np.ndarray, fine_steps: np.ndarray) -> None:
        """One evaluation: its visited cells and the steps in each, their count and its CSV
        row, each flushed."""
        self._visits_fh.write(np.asarray(fine_cells, dtype="<u2").tobytes())
        self._visits_fh.flush()
        self._steps_fh.write(np.asarray(fine_steps, dtype="<u2").tobytes())
        self._steps_fh.flush()
        self._index_fh.write(np.array([len(fine_cells)], dtype="<u4").tobytes())
        self._index_fh.flush()
        self._csv_fh.write(format_row(row))
        self._csv_fh.flush()
        self.rows += 1

    def close(self) -> None:
        for fh in (self._csv_fh, self._visits_fh, self._steps_fh, self._index_fh):
            if fh is not None:
                fh.close()
        self._csv_fh = self._visits_fh = self._steps_fh = self._index_fh = None

    def _complete_rows(self) -> int:
        if not self.csv.exists():
            return 0
        data = self.csv.read_bytes()
        lines = data.split(b"\n")
        if not data.endswith(b"\n"):
            lines = lines[:-1]  # torn last line
        return max(0, sum(1 for ln in lines if ln) - 1)  # less the header

    def _cells_on_disk(self) -> int:
        """Cells whose id and step count are both whole on disk."""
        sizes = [p.stat().st_size // 2 if p.exists() else 0 for p in (self.visits, self.steps)]
        return min(sizes)

    def _read_index(self) -> np.ndarray:
        if not self.index.exists():
            return np.zeros(0, dtype=np.uint32)
        raw = self.index.read_bytes()
        return np.frombuffer(raw[: len(raw) // 4 * 4], dtype="<u4")

    # -- reading -----------------------------------------------------------------------------
    def read_table(self) -> dict[str, np.ndarray]:
        """evaluations.csv as columns of numpy arrays (no pandas needed)."""
        with open(self.csv, newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if r.get("tick") not in (None, "")]
        out = {}
        for c in COLUMNS:
            vals = [r[c] for r in rows]
            if c == "outcome":
                out[c] = np.array(vals)
            else:
                out[c] = np.array([float(v) if v != "" else np.nan for v in vals])
        return out

    def read_visits(self, *, steps: bool = False) -> list[np.ndarray]:
        """Every whole evaluation's cells, or with `steps` the steps spent in each (a write
        cut short by a full disk can leave part of one: the cells are written before their
        count, so every count's cells are there)."""
        counts = self._read_index()
        path = self.steps if steps else self.visits
        raw = path.read_bytes() if path.exists() else b""
        ids = np.frombuffer(raw[: len(raw) // 2 * 2], dtype="<u2").astype(np.uint16)  # writable
        whole = int(np.searchsorted(np.cumsum(counts), len(ids), side="right"))
        counts = counts[:whole]
        return np.split(ids[: int(counts.sum())], np.cumsum(counts)[:-1]) if len(counts) else []


class RunFiles:
    """The in-process runner's run directory: the table and the robot's checkpoints."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.table = RunTable(self.directory)
        self.checkpoints = Checkpoints(self.directory)

    def resume(self) -> tuple[int, bytes | None]:
        """Open for appending after the last checkpoint; returns (evaluations done, state)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        done, state = self.checkpoints.read()
        self.table.open(done)
        return done, state

    def append(self, row: dict, fine_cells: np.ndarray, fine_steps: np.ndarray) -> None:
        self.table.append(row, fine_cells, fine_steps)

    def checkpoint(self, evaluations: int, state: bytes) -> None:
        self.checkpoints.write(evaluations, state)

    def close(self) -> None:
        self.table.close()


class Pairs:
    """An evaluation's two halves, the agent's report and the world's trace, met by (robot,
    evaluation): whichever comes second completes it. A redone evaluation (an agent or world
    restarted mid-evaluation) replaces the half it had."""

    def __init__(self) -> None:
        self._reports: dict[tuple[int, int], Any] = {}
        self._traces: dict[tuple[int, int], Any] = {}

    def report(self, report: Any) -> tuple[Any, Any] | None:
        key = (int(report.robot_id), int(report.evaluation))
        self._reports[key] = report
        return self._met(key)

    def trace(self, robot_id: int, evaluation: int, trace: Any) -> tuple[Any, Any] | None:
        key = (int(robot_id), int(evaluation))
        self._traces[key] = trace
        return self._met(key)

    def held_traces(self) -> list[tuple[int, int, Any]]:
        """The world's traces still waiting for their report: (robot, evaluation, trace)."""
        return [(r, e, t) for (r, e), t in self._traces.items()]

    def pending(self, robot_id: int) -> str:
        """What of `robot_id` waits for its other half ("" if nothing): for a stall warning."""
        said = []
        reports = sorted(e for r, e in self._reports if r == robot_id)
        traces = sorted(e for r, e in self._traces if r == robot_id)
        if reports:
            said.append(f"the agent's report of evaluation {reports[-1]} has no world trace")
        if traces:
            said.append(f"the world's trace of evaluation {traces[-1]} has no agent report")
        return ", ".join(said)

    def _met(self, key: tuple[int, int]) -> tuple[Any, Any] | None:
        if key in self._reports and key in self._traces:
            return self._reports.pop(key), self._traces.pop(key)
        return None
