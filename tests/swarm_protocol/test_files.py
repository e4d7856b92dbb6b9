"""How every process writes its files."""

import pytest

from swarm_protocol.files import write_atomic


def test_write_atomic_replaces_the_file_or_leaves_the_old_one(tmp_path):
    path = tmp_path / "state.bin"
    write_atomic(path, b"old")
    write_atomic(path, b"new")
    assert path.read_bytes() == b"new"
    with pytest.raises(OSError):
        write_atomic(tmp_path / "missing" / "state.bin", b"x")
    assert path.read_bytes() == b"new"
