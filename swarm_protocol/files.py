"""Files every process writes the same way."""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path

#: Exit status of a process that stopped because it could not write (disk full, read-only
#: or missing run directory). Its last checkpoint is intact; a launcher does not restart it.
EXIT_WRITE_FAILED = 3


def write_atomic(path: Path, data: bytes) -> None:
    """Replace `path` with `data` so a reader sees the old or the new file, never half.

    Write to a temporary file beside it, then rename (atomic on POSIX). A full disk or an
    unwritable directory raises OSError before the old file is touched.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def die_with_parent() -> None:
    """For ``subprocess.Popen(preexec_fn=...)``: on Linux, the child gets SIGTERM when the
    process that started it dies, however it dies (even by SIGKILL), so a killed launcher
    leaves no world, observer or agent running. Elsewhere it does nothing."""
    import ctypes
    import signal
    import sys

    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


# -- the results layout, shared by both shells ---------------------------------------------
def arena_label(arena: str) -> str:
    """The directory name of an arena: a packaged name as it is, a file by its stem."""
    return Path(arena).stem


def run_directory(root: Path, arena: str, fitness: str, run: int) -> Path:
    """``<root>/<arena>/<fitness>/run-<NN>``: one robot's results and checkpoints. Robot k of a
    swarm is run k of an in-process experiment (the same seeds), and their directories have
    the same name, files and columns."""
    return Path(root) / arena_label(arena) / fitness / f"run-{int(run):02d}"


_MAGIC = b"CSW1"


def _write_all(fd: int, data: bytes) -> None:
    """All of `data` to `fd`. `os.write` may write less than it is given without an error:
    on a disk that fills, the first write wrote 8,192 bytes of a checkpoint and returned, and
    only the next would have raised ENOSPC (a 16 MB tmpfs filled during `replicate`). A
    checkpoint renamed after such a write was torn, and the rerun that should resume from
    it failed ("Unpack failed: incomplete input")."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        if written == 0:  # no progress and no error: as full as a disk gets
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view = view[written:]


class Checkpoints:
    """A robot's checkpoints in its run directory: ``state-<n>.bin``, the state after its
    n-th completed evaluation.

    Each is written to a temporary file, renamed to its own new name (atomic), and only then
    is the one before it removed, so a reader always finds a whole checkpoint. Renaming to a
    new name, not over one file: ext4 flushes a file renamed over another to disk
    (``auto_da_alloc``), which took 11-13 ms for the 44 checkpoints of one evaluation of the
    paper protocol against 2.5-3 ms this way, measured on this project's machine (about 20 s
    of a worker's 20 minutes). A ``state.bin`` of an older run directory is still read.
    """

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.legacy = self.directory / "state.bin"
        self._prefix = os.path.join(str(self.directory), "state-")  # paths as strings: cheap
        self._written: list[str] | None = None  # files on disk, once listed

    def _files(self) -> list[Path]:
        """The checkpoint files present, oldest first (an older layout's state.bin first)."""
        numbered = []
        for path in self.directory.glob("state-*.bin"):
            number = path.name[len("state-") : -len(".bin")]
            if number.isdigit():
                numbered.append((int(number), path))
        legacy = [self.legacy] if self.legacy.exists() else []
        return legacy + [path for _, path in sorted(numbered)]

    @property
    def latest(self) -> Path | None:
        found = self._files()
        return found[-1] if found else None

    def read(self) -> tuple[int, bytes | None]:
        """(evaluations the newest checkpoint covers, its state), or (0, None) without one."""
        path = self.latest
        if path is None:
            return 0, None
        raw = path.read_bytes()
        if len(raw) < 12 or raw[:4] != _MAGIC:
            raise ValueError(f"{path}: not a curiosity-swarm checkpoint")
        return int.from_bytes(raw[4:12], "little"), raw[12:]

    def write(self, evaluations: int, state: bytes) -> None:
        """Record that `evaluations` are complete, with the state to resume from."""
        if self._written is None:  # listed once: later checkpoints know what they replace
            self.directory.mkdir(parents=True, exist_ok=True)
            self._written = [str(p) for p in self._files()]
        new = f"{self._prefix}{evaluations}.bin"
        tmp = new + ".tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(fd, _MAGIC + evaluations.to_bytes(8, "little") + state)
        except BaseException:  # a full disk (or an interrupt): the one before stays newest
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        os.close(fd)
        os.replace(tmp, new)
        for path in self._written:
            if path != new:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(path)
        self._written = [new]
