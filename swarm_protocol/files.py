"""Files every process writes the same way."""

from __future__ import annotations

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
