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
    assert sorted(p.name for p in (tmp_path / "run-00").iterdir()) == ["state-26.bin"]


def test_a_checkpoint_written_in_pieces_is_written_whole(tmp_path, monkeypatch):
    real = os.write
    monkeypatch.setattr(files.os, "write", lambda fd, data: real(fd, bytes(data[:100])))
    files.Checkpoints(tmp_path / "run-00").write(3, b"x" * 1234)
    monkeypatch.undo()
    assert files.Checkpoints(tmp_path / "run-00").read() == (3, b"x" * 1234)
