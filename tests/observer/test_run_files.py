"""A run directory: checkpoints (the newest whole one wins; the older layouts' files read,
then removed), a table and visits that read back whole whatever a crash or a full disk cut
short."""

import numpy as np

from observer.results import COLUMNS, RunFiles, RunTable
from swarm_protocol.files import _MAGIC, Checkpoints


def _names(directory):
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("state"))


def test_each_checkpoint_is_read_back_from_two_files(tmp_path):
    files = RunFiles(tmp_path / "run-00")
    assert files.resume() == (0, None)
    for n in (1, 2, 3):
        files.checkpoint(n, f"state {n}".encode())
        assert Checkpoints(tmp_path / "run-00").read() == (n, f"state {n}".encode())
    files.close()
    assert _names(files.directory) == ["state-a.bin", "state-b.bin"]


def test_a_run_directory_of_numbered_checkpoints_resumes_from_the_newest(tmp_path):
    """The layout before this one: ``state-<n>.bin``, the one before removed after the
    rename (a run that died in between left two)."""
    directory = tmp_path / "run-00"
    directory.mkdir()
    for n in (6, 7):  # state-6 was not removed yet when the run died
        (directory / f"state-{n}.bin").write_bytes(_MAGIC + n.to_bytes(8, "little") + b"s%d" % n)
    (directory / "state-8.bin.tmp").write_bytes(b"torn")  # never renamed: not a checkpoint
    files = RunFiles(directory)
    assert files.resume() == (7, b"s7")
    files.checkpoint(8, b"s8")
    files.close()
    assert "state-6.bin" not in _names(directory) and "state-7.bin" not in _names(directory)
    assert Checkpoints(directory).read() == (8, b"s8")


def test_a_run_directory_of_the_older_layout_resumes_and_moves_on(tmp_path):
    """Before numbered checkpoints, one ``state.bin`` was replaced in place."""
    directory = tmp_path / "run-00"
    directory.mkdir()
    (directory / "state.bin").write_bytes(_MAGIC + (4).to_bytes(8, "little") + b"old")
    files = RunFiles(directory)
    assert files.resume() == (4, b"old")
    files.checkpoint(5, b"new")
    files.close()
    assert _names(directory) == ["state-a.bin"]
    assert Checkpoints(directory).read() == (5, b"new")


def _row(evaluation):
    row = dict.fromkeys(COLUMNS, 0)
    row.update(evaluation=evaluation, fitness=1.5, tick=10 * (evaluation + 1), outcome="first")
    return row


def test_visits_read_back_whole_after_writes_cut_short(tmp_path):
    """A full disk can cut the last write of cells, of their count or of the row short; what
    is read back (for the summary, or by a restarted observer) is every whole evaluation."""
    table = RunTable(tmp_path / "run-00")
    assert table.open() == 0
    cells = [np.array([3, 4, 5], np.uint16), np.array([7], np.uint16)]
    for e, c in enumerate(cells):
        table.append(_row(e), c, c + 1)
    table.close()
    with open(table.visits, "ab") as fh:
        fh.write(b"\x09")  # half of a third evaluation's first cell
    with open(table.index, "ab") as fh:
        fh.write(b"\x01\x00")  # half of its count
    with open(table.csv, "a") as fh:
        fh.write("2,1.0,")  # and a torn row
    assert [v.tolist() for v in table.read_visits()] == [[3, 4, 5], [7]]
    again = RunTable(tmp_path / "run-00")  # a restarted observer keeps the two rows and cells
    assert again.open() == 2
    assert again.read_table()["evaluation"].tolist() == [0, 1]
    assert [v.tolist() for v in again.read_visits()] == [[3, 4, 5], [7]]
    again.append(_row(2), np.array([1], np.uint16), np.array([9], np.uint16))
    again.close()
    assert [v.tolist() for v in again.read_visits()] == [[3, 4, 5], [7], [1]]
    assert [v.tolist() for v in again.read_visits(steps=True)] == [[4, 5, 6], [8], [9]]


def test_a_row_whose_visits_never_reached_the_disk_is_not_kept(tmp_path):
    table = RunTable(tmp_path / "run-00")
    table.open()
    table.append(_row(0), np.array([3], np.uint16), np.array([1], np.uint16))
    table.close()
    with open(table.csv, "a") as fh:  # a row without its cells (not how we write, but a
        fh.write(",".join("0" for _ in COLUMNS) + "\n")  # hand-edited file must not break it)
    assert RunTable(tmp_path / "run-00").open() == 1


def test_a_rows_cells_by_their_exact_type_are_what_the_general_path_writes():
    """`format_row` writes Python floats, ints, bools and plain text by their type; anything
    else, or text that needs quoting, takes `_cell` and the csv module. Both give the same
    line, and the csv module reads the line back: floats to the same bits, NaN as empty."""
    import csv
    import io
    import math

    from observer.results import _cell, _format_cells, format_row

    rng = np.random.default_rng(11)
    specials = [math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1e300, 0.1 + 0.2]
    for k in range(300):
        row = {}
        for j, c in enumerate(COLUMNS):
            kind = (k + j) % 9
            row[c] = [
                float(rng.normal() * 10.0 ** rng.integers(-8, 8)),
                specials[(k * 7 + j) % len(specials)],
                int(rng.integers(-(2**62), 2**62)),
                bool(rng.integers(2)),
                ["accepted", "rejected", "restart"][k % 3],
                np.bool_(rng.integers(2)),
                np.int64(rng.integers(-1000, 1000)),
                'a "quoted", text' if k % 2 else "two\nlines",
                rng.integers(10),
            ][kind]
        line = format_row(row)
        assert line == _format_cells([_cell(row[c]) for c in COLUMNS])
        (cells,) = list(csv.reader(io.StringIO(line)))
        for c, cell in zip(COLUMNS, cells, strict=True):
            v = row[c]
            if type(v) is float:
                assert cell == "" if math.isnan(v) else float(cell) == v
                if not math.isnan(v):
                    assert math.copysign(1.0, float(cell)) == math.copysign(1.0, v)
            elif isinstance(v, (bool, np.bool_)):
                assert cell == ("1" if v else "0")
            elif isinstance(v, str):
                assert cell == v
            else:
                assert int(cell) == int(v)
