"""How every process writes its files."""

import errno
import os

import pytest

from swarm_protocol import files
from swarm_protocol.files import write_atomic


def test_write_atomic_replaces_the_file_or_leaves_the_old_one(tmp_path):
    path = tmp_path / "state.bin"
    write_atomic(path, b"old")
    write_atomic(path, b"new")
    assert path.read_bytes() == b"new"
    with pytest.raises(OSError):
        write_atomic(tmp_path / "missing" / "state.bin", b"x")
    assert path.read_bytes() == b"new"


class _FillingDisk:
    """`os.write` on a disk that fills: the first call writes `first` bytes and returns
    (no error), every later one raises ENOSPC, as a 16 MB tmpfs did mid-checkpoint."""

    def __init__(self, first: int) -> None:
        self.first, self.calls, self.real = first, 0, os.write

    def __call__(self, fd, data):
        self.calls += 1
        if self.calls == 1:
            return self.real(fd, bytes(data[: self.first]))
        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_checkpoint_cut_short_by_a_full_disk_raises_and_leaves_the_last_whole_one(
    tmp_path, monkeypatch
):
    checkpoints = files.Checkpoints(tmp_path / "run-00")
    checkpoints.write(26, b"state after 26" * 1000)
    disk = _FillingDisk(first=8192)
    monkeypatch.setattr(files.os, "write", disk)
    with pytest.raises(OSError, match="No space left"):
        checkpoints.write(27, b"state after 27" * 1000)
    monkeypatch.undo()
    assert disk.calls == 2  # the short write did not end the write
    assert files.Checkpoints(tmp_path / "run-00").read() == (26, b"state after 26" * 1000)
    assert sorted(p.name for p in (tmp_path / "run-00").iterdir()) == [
        "state-a.bin", "state-b.bin",  # 26 whole, 27 torn
    ]  # fmt: skip
    checkpoints.write(27, b"state after 27")  # the disk freed: the torn one is written again
    assert files.Checkpoints(tmp_path / "run-00").read() == (27, b"state after 27")
    checkpoints.write(28, b"state after 28")  # then the other
    assert files.Checkpoints(tmp_path / "run-00").read() == (28, b"state after 28")


def test_a_checkpoint_written_in_pieces_is_written_whole(tmp_path, monkeypatch):
    real = os.write
    monkeypatch.setattr(files.os, "write", lambda fd, data: real(fd, bytes(data[:100])))
    files.Checkpoints(tmp_path / "run-00").write(3, b"x" * 1234)
    monkeypatch.undo()
    assert files.Checkpoints(tmp_path / "run-00").read() == (3, b"x" * 1234)


def test_checkpoints_alternate_between_two_files_and_the_newer_whole_one_is_read(tmp_path):
    run = tmp_path / "run-00"
    checkpoints = files.Checkpoints(run)
    assert checkpoints.read() == (0, None)
    for n in range(1, 6):
        checkpoints.write(n, b"s%d" % n * (n * 300))  # longer and longer
    checkpoints.write(6, b"short")  # shorter than the file it overwrites
    a, b = (run / "state-a.bin").read_bytes(), (run / "state-b.bin").read_bytes()
    assert files.Checkpoints(run).read() == (6, b"short")
    assert len(b) == files._SLOT_HEADER + 5  # no tail of the state before
    # a later process writes over the older one, not over the newest
    later = files.Checkpoints(run)
    later.write(7, b"seven")
    assert (run / "state-b.bin").read_bytes() == b and files.Checkpoints(run).read() == (
        7,
        b"seven",
    )
    assert (run / "state-a.bin").read_bytes() != a


@pytest.mark.parametrize("keep", [0, 3, 12, files._SLOT_HEADER, files._SLOT_HEADER + 40, -1])
def test_a_torn_checkpoint_is_passed_over_for_the_whole_one_before_it(tmp_path, keep):
    """A write cut short anywhere (a crash, a full disk) leaves the other file to resume
    from; a flipped byte fails the CRC the same way."""
    run = tmp_path / "run-00"
    checkpoints = files.Checkpoints(run)
    checkpoints.write(10, b"ten" * 100)
    checkpoints.write(11, b"eleven" * 100)
    newest = run / "state-b.bin"
    raw = newest.read_bytes()
    if keep == -1:  # whole length, one byte of the state changed
        newest.write_bytes(raw[:-1] + bytes([raw[-1] ^ 1]))
    else:
        newest.write_bytes(raw[:keep])
    assert files.Checkpoints(run).read() == (10, b"ten" * 100)


def test_the_evaluations_a_progress_bar_reads_are_those_of_the_newest_whole_file(tmp_path):
    run = tmp_path / "run-00"
    checkpoints = files.Checkpoints(run)
    assert checkpoints.evaluations() == 0
    checkpoints.write(4, b"four" * 50)
    checkpoints.write(5, b"five" * 50)
    assert checkpoints.evaluations() == 5
    newest = run / "state-b.bin"
    newest.write_bytes(newest.read_bytes()[:60])  # cut short
    assert checkpoints.evaluations() == 4 == checkpoints.read()[0]
    (run / "state-9.bin").write_bytes(files._MAGIC + (9).to_bytes(8, "little") + b"x")
    assert checkpoints.evaluations() == 9  # an older layout's file, by its header


def test_a_file_that_is_no_checkpoint_is_an_error_not_a_fresh_start(tmp_path):
    run = tmp_path / "run-00"
    run.mkdir()
    (run / "state-a.bin").write_bytes(b"this is not a checkpoint at all")
    with pytest.raises(ValueError, match="not a curiosity-swarm checkpoint"):
        files.Checkpoints(run).read()
