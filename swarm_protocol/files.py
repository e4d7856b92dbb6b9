"""Files every process writes the same way."""

from __future__ import annotations

import contextlib
import errno
import os
import zlib
from pathlib import Path

from swarm_protocol.errors import SwarmError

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


#: the files a run directory keeps open while its run goes on: ``evaluations.csv`` and the
#: three visit files (`observer.results.RunTable`)
FILES_PER_RUN = 4
_SPARE_FILES = 256  # for the rest of a process: sockets, zenoh, numba's cache, recordings


def allow_open_files(runs: int, what: str, *, per_run: int = FILES_PER_RUN) -> None:
    """Let this process keep `runs` run directories' files open, `per_run` each: raise its
    soft limit of open files (RLIMIT_NOFILE) to what they need, within its hard limit. Many
    Linux machines start processes at a soft limit of 1,024, and an experiment of more than
    about 250 runs in one process failed mid-set-up with "Too many open files". Raises
    SwarmError, before any file is touched, if the hard limit is lower than what they need."""
    try:
        import resource
    except ImportError:  # not POSIX: the limit is the platform's
        return
    needed = runs * per_run + _SPARE_FILES
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY or needed <= soft:
        return
    if hard != resource.RLIM_INFINITY and needed > hard:
        raise SwarmError(
            f"{what} keeps {runs} runs' files open ({needed} files with the process's own), "
            f"but this process may open at most {hard} (`ulimit -Hn`): raise that limit, or "
            f"run fewer runs at once"
        )
    resource.setrlimit(resource.RLIMIT_NOFILE, (needed, hard))


# -- the results layout, shared by both shells ---------------------------------------------
def arena_label(arena: str) -> str:
    """The directory name of an arena: a packaged name as it is, a file by its stem."""
    return Path(arena).stem


def run_directory(root: Path, arena: str, fitness: str, run: int) -> Path:
    """``<root>/<arena>/<fitness>/run-<NN>``: one robot's results and checkpoints. Robot k of a
    swarm is run k of an in-process experiment (the same seeds), and their directories have
    the same name, files and columns."""
    return Path(root) / arena_label(arena) / fitness / f"run-{int(run):02d}"


_MAGIC = b"CSW1"  # a checkpoint of the older layouts (`Checkpoints`): magic, evaluations, state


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
    """A robot's checkpoints in its run directory: two files, ``state-a.bin`` and
    ``state-b.bin``, written in turn, each holding the state after a number of completed
    evaluations; the newer whole one is the robot's checkpoint.

    A checkpoint overwrites the older of the two in place, with a header that says how long
    it is and a CRC-32 of it (`_SLOT_HEADER`): a write cut short (a crash, a full disk) leaves
    that file torn, which a reader tells by its length or CRC and passes over, and the other
    file whole. Overwriting in place makes no change to the directory: a checkpoint of 3 kB
    took 7.6 us, against 76-84 us to write a new file, rename it to its own new name and
    remove the one before it (the layout before this one, ``state-<n>.bin``), and 250-300 us
    to rename it over the old one (ext4's ``auto_da_alloc`` then writes it to disk), measured
    on this project's machine; at 1,024 runs of 400 steps an evaluation those 80 us were a
    tenth of the runner's time. Older layouts (``state-<n>.bin``, and a ``state.bin``
    replaced in place) are still read, and removed once a checkpoint of this one is written.
    """

    _SLOTS = ("state-a.bin", "state-b.bin")

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.legacy = self.directory / "state.bin"
        self._slots = [os.path.join(str(self.directory), name) for name in self._SLOTS]
        self._next: int | None = None  # the slot the next write overwrites, once known
        self._older: list[Path] = []  # files of an older layout, removed after a write

    def _older_layout(self) -> list[Path]:
        """Files of the older layouts present: ``state.bin``, then ``state-<n>.bin`` by n."""
        numbered = []
        for path in self.directory.glob("state-*.bin"):
            number = path.name[len("state-") : -len(".bin")]
            if number.isdigit():
                numbered.append((int(number), path))
        legacy = [self.legacy] if self.legacy.exists() else []
        return legacy + [path for _, path in sorted(numbered)]

    def _read_slot(self, index: int) -> tuple[int, bytes] | None:
        """(evaluations, state) of a whole slot; None if it is missing or torn."""
        try:
            with open(self._slots[index], "rb") as fh:
                raw = fh.read()
        except FileNotFoundError:
            return None
        return _parse_slot(raw, self._slots[index])

    def read(self) -> tuple[int, bytes | None]:
        """(evaluations the newest whole checkpoint covers, its state), or (0, None) without
        one. A file that is no checkpoint at all (another magic) is an error."""
        found = []
        for path in self._older_layout():
            raw = path.read_bytes()
            if len(raw) < 12 or raw[:4] != _MAGIC:
                raise ValueError(f"{path}: not a curiosity-swarm checkpoint")
            found.append((int.from_bytes(raw[4:12], "little"), 0, raw[12:]))
        for index in range(len(self._slots)):
            slot = self._read_slot(index)
            if slot is not None:
                found.append((slot[0], 1, slot[1]))  # a tie goes to this layout
        if not found:
            return 0, None
        evaluations, _, state = max(found, key=lambda f: (f[0], f[1]))
        return evaluations, state

    def evaluations(self) -> int:
        """How many evaluations the newest checkpoint covers, from the files' headers and
        sizes alone (a progress bar's cheap read: a CRC it does not check could only make it
        count a torn checkpoint, one evaluation early)."""
        best = 0
        for path in self._older_layout():
            with open(path, "rb") as fh:
                best = max(best, int.from_bytes(fh.read(12)[4:12], "little"))
        for path in self._slots:
            try:
                with open(path, "rb") as fh:
                    head = fh.read(_SLOT_HEADER)
                    size = os.fstat(fh.fileno()).st_size
            except FileNotFoundError:
                continue
            header = _slot_header(head)
            if header is not None and size >= _SLOT_HEADER + header[1]:
                best = max(best, header[0])
        return best

    def write(self, evaluations: int, state: bytes) -> None:
        """Record that `evaluations` are complete, with the state to resume from."""
        if self._next is None:  # once: which slot is older, what an older layout left
            self.directory.mkdir(parents=True, exist_ok=True)
            done = [-1 if slot is None else slot[0] for slot in map(self._read_slot, (0, 1))]
            self._next = 0 if max(done) < 0 else 1 - done.index(max(done))
            self._older = self._older_layout()
        header = evaluations.to_bytes(8, "little") + len(state).to_bytes(8, "little")
        crc = zlib.crc32(state, zlib.crc32(header))
        data = _MAGIC_SLOT + header + crc.to_bytes(4, "little") + state
        fd = os.open(self._slots[self._next], os.O_WRONLY | os.O_CREAT, 0o644)
        try:  # a failure leaves this slot torn and the other whole: the next write retries it
            _write_all(fd, data)
            os.ftruncate(fd, len(data))  # a longer state before it leaves no tail
        finally:
            os.close(fd)
        self._next = 1 - self._next
        for path in self._older:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        self._older = []


# a slot of `Checkpoints`: magic, evaluations (u64), state length (u64), CRC-32 of the two
# fields and the state (u32), all little-endian, then the state
_MAGIC_SLOT = b"CSW2"
_SLOT_HEADER = 4 + 8 + 8 + 4


def _slot_header(head: bytes) -> tuple[int, int] | None:
    """(evaluations, state length) from a slot file's first bytes; None if they are too few
    for its header or another file's."""
    if len(head) < _SLOT_HEADER or head[:4] != _MAGIC_SLOT:
        return None
    return int.from_bytes(head[4:12], "little"), int.from_bytes(head[12:20], "little")


def _parse_slot(raw: bytes, path: str) -> tuple[int, bytes] | None:
    """A slot file's (evaluations, state), or None if it is torn (too short for its header
    or its length, or a CRC that does not match)."""
    if len(raw) >= 4 and raw[:4] != _MAGIC_SLOT:
        raise ValueError(f"{path}: not a curiosity-swarm checkpoint")
    header = _slot_header(raw)
    if header is None:
        return None
    evaluations, length = header
    state = raw[_SLOT_HEADER : _SLOT_HEADER + length]
    if len(state) != length:
        return None
    if zlib.crc32(state, zlib.crc32(raw[4:20])) != int.from_bytes(raw[20:24], "little"):
        return None
    return evaluations, state
