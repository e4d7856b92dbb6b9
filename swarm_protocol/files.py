"""Files every process writes the same way."""

from __future__ import annotations

import os
from pathlib import Path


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
