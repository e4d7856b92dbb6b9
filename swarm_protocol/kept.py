"""World traces kept in a run directory across a stop: the observer's that wait for their
reports (``held-traces.bin``) and the world's that the observer has not confirmed
(``world-traces.bin``). A file holds ``[[robot id, trace payload], ...]`` in msgpack; no file
means none are kept."""

from __future__ import annotations

from pathlib import Path

from swarm_protocol import codec
from swarm_protocol.errors import MessageError
from swarm_protocol.files import write_atomic
from swarm_protocol.messages import TraceMessage


def read_traces(path: Path, kind: str) -> list[tuple[int, TraceMessage, bytes]]:
    """The traces kept in `path` (none if it is absent): (robot id, trace, payload). A file
    that cannot be read or decoded raises `MessageError` of `kind`, naming it."""
    if not path.exists():
        return []
    try:
        kept = codec.unpackb(path.read_bytes())
    except (OSError, ValueError, TypeError) as exc:  # msgpack's errors are ValueErrors
        raise MessageError(kind, f"{path}: {exc}") from None
    if not isinstance(kept, list):
        raise MessageError(kind, f"{path} does not hold a list")
    out = []
    for item in kept:
        if not (isinstance(item, list) and len(item) == 2 and type(item[0]) is int):
            raise MessageError(kind, f"{path}: not [robot, trace] pairs")
        try:
            trace = codec.decode(item[1], "trace", robot_id=item[0])
        except MessageError as err:
            raise MessageError(kind, f"{path}: {err}") from None
        out.append((item[0], trace, bytes(item[1])))
    return out


def write_traces(path: Path, traces: list[tuple[int, bytes]]) -> None:
    """Keep (robot id, trace payload) pairs in `path`, atomically; no pairs, no file."""
    if traces:
        write_atomic(path, codec.packb([[robot_id, payload] for robot_id, payload in traces]))
    else:
        path.unlink(missing_ok=True)
