"""What a run directory records about how it was made: versions, commit, command, seeds."""

from __future__ import annotations

import csv
import datetime as dt
import functools
import platform
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

from swarm_protocol.errors import ConfigError

# every package whose version can change a result (numba and llvmlite compile the per-tick
# loops), or the files that hold it
PACKAGES = (
    "curiosity-swarm",
    "numpy",
    "numba",
    "llvmlite",
    "pymunk",
    "eclipse-zenoh",
    "msgpack",
    "rerun-sdk",
    "scipy",
    "matplotlib",
)


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@functools.cache
def git_commit() -> str:
    """The commit of the source tree (with ``-dirty`` if it has changes), or ``unknown``: the
    one this process first saw, so that a study running for hours reports the code it started
    with, not a commit made beside it meanwhile."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout
        return head + ("-dirty" if dirty.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def invocation() -> str:
    """This process's command line, as a user would type it."""
    return " ".join([Path(sys.executable).name, "-m", "experiments", *sys.argv[1:]])


def meta_table(seed: int, runs: int) -> dict:
    return {
        "command": invocation(),
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "git_commit": git_commit(),
        "host": platform.node(),
        "versions": versions(),
        "seeds": {f"run-{k:02d}": {"entropy": seed, "spawn_key": [k]} for k in range(runs)},
        "seed_rule": "run k of every (arena, fitness) uses "
        "numpy.random.SeedSequence(entropy=seed, spawn_key=(k,))",
    }


def check_directory(
    out: Path,
    saved: str,
    new: dict,
    *,
    force: bool,
    what: str,
    grows: Callable[[dict, dict], bool] | None = None,
) -> tuple[str, dict]:
    """Compare the tables `out`/`saved` holds (its ``[meta]`` aside) with `new`, and create
    `out` when there is nothing to compare. Returns the state and the saved tables (with their
    ``[meta]``; empty when there were none):

    - ``"resume"``: the same tables, the same experiment;
    - ``"extend"``: ``grows(old, new)`` says `new` is the same experiment at a larger budget,
      whose runs continue from their checkpoints (see `grown`);
    - ``"new"``: nothing there yet, or `force` removed what was.

    Anything else is refused, naming the tables that differ."""
    path = out / saved
    if path.exists():
        with open(path, "rb") as fh:
            saved_tables = tomllib.load(fh)
        old = {k: v for k, v in saved_tables.items() if k != "meta"}
        if old == new:
            return "resume", saved_tables
        if grows is not None and grows(old, new):
            return "extend", saved_tables
        if not force:
            diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise ConfigError(
                f"{out} holds a different {what} ({', '.join(diff)} differ); choose another "
                f"--out, or --force to overwrite it"
            )
        shutil.rmtree(out)
    elif out.exists() and any(out.iterdir()) and not force:
        raise ConfigError(
            f"{out} exists and is not a {what} directory; use --force or another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    return "new", {}


def grown(table: str, key: str, *, free: tuple[str, ...] = ()) -> Callable[[dict, dict], bool]:
    """`check_directory`'s test of a larger budget: `new` is `old` with ``table.key`` as large
    or larger, and nothing else changed but the `free` tables."""

    def grows(old: dict, new: dict) -> bool:
        before, after = old.get(table, {}).get(key), new[table][key]
        widened = {**old, table: {**old[table], key: after}, **{t: new[t] for t in free}}
        return isinstance(before, int) and before <= after and widened == new

    return grows


def extended_meta(meta: dict, change: str) -> dict:
    """`meta` with a line of its ``history`` saying when, by which commit and by which command
    `change` was made (a directory extended to a larger budget says so in its own config;
    ``command`` stays the one that created it)."""
    when = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    line = f"{when} ({git_commit()}): {change}, by `{invocation()}`"
    return {**meta, "history": [*meta.get("history", []), line]}


SESSION_FIELDS = ("started_utc", "git_commit", "host", "resumed")


def record_session(out: Path, resumed: bool) -> None:
    """Append this invocation to ``sessions.csv``: a resumed experiment says which commits and
    hosts wrote it, and when each session started."""
    path = out / "sessions.csv"
    new = not path.exists()
    with open(path, "a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=SESSION_FIELDS)
        if new:
            writer.writeheader()
        writer.writerow(
            {
                "started_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                "git_commit": git_commit(),
                "host": platform.node(),
                "resumed": resumed,
            }
        )


def read_sessions(out: Path) -> list[dict]:
    path = out / "sessions.csv"
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))
