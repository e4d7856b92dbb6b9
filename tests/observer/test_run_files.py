"""A run directory's checkpoint: numbered files, the newest wins, older ones are removed."""

import numpy as np

from observer.results import _MAGIC, SWARM_COLUMNS, RunFiles, SwarmResults


def _names(directory):
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("state"))


def test_each_checkpoint_replaces_the_one_before(tmp_path):
    files = RunFiles(tmp_path / "run-00")
    assert files.resume() == (0, None)
    for n in (1, 2, 3):
        files.checkpoint(n, f"state {n}".encode())
        assert _names(files.directory) == [f"state-{n}.bin"]
    files.close()
    assert RunFiles(tmp_path / "run-00").read_checkpoint() == (3, b"state 3")


def test_a_crash_between_rename_and_removal_resumes_from_the_newest(tmp_path):
    directory = tmp_path / "run-00"
    directory.mkdir()
    for n in (6, 7):  # state-6 was not removed yet when the run died
        (directory / f"state-{n}.bin").write_bytes(_MAGIC + n.to_bytes(8, "little") + b"s%d" % n)
    (directory / "state-8.bin.tmp").write_bytes(b"torn")  # never renamed: not a checkpoint
    files = RunFiles(directory)
    assert files.resume() == (7, b"s7")
    files.checkpoint(8, b"s8")
    files.close()
    assert "state-8.bin" in _names(directory) and "state-6.bin" not in _names(directory)
    assert "state-7.bin" not in _names(directory)


def test_a_run_directory_of_the_older_layout_resumes_and_moves_on(tmp_path):
    """Before numbered checkpoints, one ``state.bin`` was replaced in place."""
    directory = tmp_path / "run-00"
    directory.mkdir()
    (directory / "state.bin").write_bytes(_MAGIC + (4).to_bytes(8, "little") + b"old")
    files = RunFiles(directory)
    assert files.resume() == (4, b"old")
    files.checkpoint(5, b"new")
    files.close()
    assert _names(directory) == ["state-5.bin"]
    assert RunFiles(directory).read_checkpoint() == (5, b"new")


def _swarm_row(rid, evaluation):
    row = {c: 0 for c in SWARM_COLUMNS}
    row.update(robot_id=rid, evaluation=evaluation, fitness=1.5, tick=10 * (evaluation + 1))
    return row


def test_swarm_visits_read_back_whole_after_writes_cut_short(tmp_path):
    """A full disk can cut the observer's last write of cells or of their count short; what
    is read back (for summary.json, or by a restarted observer) is every whole evaluation."""
    results = SwarmResults(tmp_path)
    cells = [np.array([3, 4, 5], np.uint16), np.array([7], np.uint16)]
    for e, c in enumerate(cells):
        results.append(_swarm_row(0, e), c)
    with open(tmp_path / "visits/robot-0.bin", "ab") as fh:
        fh.write(b"\x09")  # half of a third evaluation's first cell
    with open(tmp_path / "visits/robot-0.idx", "ab") as fh:
        fh.write(b"\x01\x00")  # half of its count
    got = results.visits(0)
    assert [v.tolist() for v in got] == [[3, 4, 5], [7]]
    results.close()
    again = SwarmResults(tmp_path)  # a restarted observer keeps the two rows and their cells
    assert again.written == {(0, 0), (0, 1)}
    assert [v.tolist() for v in again.visits(0)] == [[3, 4, 5], [7]]
    again.close()
