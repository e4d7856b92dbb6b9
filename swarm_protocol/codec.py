"""msgpack with the two extras the project needs: big integers and strict decoding.

Random generator states (PCG64) hold 128-bit integers, which msgpack cannot pack natively;
they travel as extension type 1 (signed big-endian bytes). `unpackb` refuses trailing data
and bounds buffer sizes, so a hostile payload cannot exhaust memory.
"""

from __future__ import annotations

from typing import Any

import msgpack

_BIG_INT = 1
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024


def _default(obj: Any) -> Any:
    if isinstance(obj, int):
        n = (obj.bit_length() + 8) // 8
        return msgpack.ExtType(_BIG_INT, obj.to_bytes(n, "big", signed=True))
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code == _BIG_INT:
        return int.from_bytes(data, "big", signed=True)
    return msgpack.ExtType(code, data)


def packb(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_default, use_bin_type=True)


def unpackb(data: bytes, *, max_bytes: int = MAX_PAYLOAD_BYTES) -> Any:
    """Decode one msgpack object; raises ValueError (or msgpack's errors) on anything else."""
    if len(data) > max_bytes:
        raise ValueError(f"payload of {len(data)} bytes exceeds {max_bytes}")
    return msgpack.unpackb(data, ext_hook=_ext_hook, raw=False, strict_map_key=False)


# -- the wire format of the messages -----------------------------------------------------------
# Each message is a msgpack map with "v" (protocol version) and "k" (its kind); arrays travel
# as little-endian raw bytes. `decode` checks type, version, shape, finiteness and that the
# robot ids match the key they came on; anything wrong raises MessageError(kind, detail).

import math as _math  # noqa: E402
import sys as _sys  # noqa: E402

import numpy as _np  # noqa: E402

from swarm_protocol import PROTOCOL_VERSION  # noqa: E402
from swarm_protocol import messages as _m  # noqa: E402
from swarm_protocol.errors import MessageError  # noqa: E402
from swarm_protocol.keys import MAX_ROBOT_ID  # noqa: E402

MAX_ROBOTS_PER_MESSAGE = 100_000
# wire dtype -> (itself, its native-order twin), built once: dtype construction is not free
_DTYPES = {
    name: (_np.dtype(name), _np.dtype(name).newbyteorder("="))
    for name in ("<f8", "<f4", "<i8", "<u2", "u1")
}
_F8, _F8N = _DTYPES["<f8"]
_I8, _I8N = _DTYPES["<i8"]
_U1 = _DTYPES["u1"][0]
_BYTES = (bytes, bytearray)
# The sense and the act are decoded and encoded every tick by every agent, each time with caches
# that the swarm's other processes have flushed, where each numpy call costs 15-40 us instead
# of 2-5 (docs/results/benchmarks.md). So their paths make as few numpy calls as they can:
# on a little-endian machine the wire order is the native one, and a buffer's writable copy is
# a bytearray viewed as an array, one call instead of frombuffer().astype().
_WIRE_IS_NATIVE = _sys.byteorder == "little"
_sum, _min = _np.add.reduce, _np.minimum.reduce  # without ndarray.sum's Python wrapper


def _arr(a: _np.ndarray, dtype: str) -> bytes:
    return _np.ascontiguousarray(a, dtype=dtype).tobytes()


def _concat(parts: list, dtype: str) -> bytes:
    return b"".join([_np.ascontiguousarray(a, dtype=dtype).tobytes() for a in parts])


def _copy(raw: bytes, wire: _np.dtype, native: _np.dtype) -> _np.ndarray:
    """A writable native-order array of the little-endian buffer `raw`."""
    if _WIRE_IS_NATIVE:
        return _np.frombuffer(bytearray(raw), dtype=native)
    return _np.frombuffer(raw, dtype=wire).astype(native)


_XY, _POSE = 1, 2  # a Sense's optional parts


def encode(msg: object) -> bytes:
    """The msgpack payload of a message object."""
    if isinstance(msg, _m.Sense):
        # per tick: every number in one little-endian float64 buffer (readings, translation,
        # rotation, then the optional position and start pose), one copy and one check to decode
        parts = [msg.readings, msg.translation_units, msg.rotation_deg]
        layout = 0
        if msg.xy is not None:
            parts.append(msg.xy)
            layout |= _XY
        if msg.start_pose is not None:
            parts.append(msg.start_pose)
            layout |= _POSE
        d = {
            "k": "sense",
            "tick": msg.tick,
            "robots": list(msg.robot_ids),
            "inc": msg.incarnation,
            "layout": layout,
            "f": _concat(parts, "<f8"),
        }
    elif isinstance(msg, _m.Act):
        floats = [msg.commands] if msg.place is None else [msg.commands, msg.place]
        d = {
            "k": "act",
            "tick": msg.tick,
            "robots": list(msg.robot_ids),
            "f": _concat(floats, "<f8") if floats[1:] else _arr(msg.commands, "<f8"),
            "i": _arr(msg.evaluation, "<i8") + _arr(msg.step, "<i8"),
            "done": _arr(msg.done, "u1"),
            "place": msg.place is not None,
        }
    elif isinstance(msg, _m.EvalReport):
        d = {
            "k": "eval",
            "robot": msg.robot_id,
            "evaluation": msg.evaluation,
            "tick": msg.tick,
            "fitness": msg.fitness,
            "parent_fitness": msg.parent_fitness,
            "sigma": msg.sigma,
            "outcome": msg.outcome,
            "restarted": msg.restarted,
            "restarts": msg.restarts,
            "sms_count": msg.sms_count,
        }
    elif isinstance(msg, _m.TraceMessage):
        d = {
            "k": "trace",
            "robot": msg.robot_id,
            "evaluation": msg.evaluation,
            "tick": msg.tick,
            "cells": _arr(msg.fine_cells, "<u2"),
            "steps": _arr(msg.fine_steps, "<u2"),
            "end": [msg.end_xy[0], msg.end_xy[1], msg.end_heading_rad],
            "goal_distance": msg.goal_distance_units,
            "goal": msg.goal_reached,
            "path": msg.path_units,
        }
        if msg.path_xy is not None:
            d["path_xy"] = _arr(msg.path_xy, "<f4")
    elif isinstance(msg, _m.SmsTrace):
        d = {
            "k": "clusters",
            "robot": msg.robot_id,
            "evaluation": msg.evaluation,
            "clusters": _arr(msg.clusters, "<u2"),
            "dim": int(msg.centroids.shape[1]) if msg.centroids.ndim == 2 else 0,
            "centroids": _arr(msg.centroids, "<f4"),
            "counts": _arr(msg.counts, "<i8"),
            "inherited": int(msg.inherited),
        }
    elif isinstance(msg, _m.SmsShare):
        d = {"k": "sms", "robot": msg.robot_id, "evaluation": msg.evaluation, "table": msg.table}
    elif isinstance(msg, _m.WorldSnapshot):
        d = {
            "k": "snapshot",
            "tick": msg.tick,
            "robots": list(msg.robot_ids),
            "xy": _arr(msg.xy, "<f8"),
            "heading": _arr(msg.heading_rad, "<f8"),
        }
        if msg.readings is not None:
            d["readings"] = _arr(msg.readings, "<f4")
    elif isinstance(msg, _m.WorldStatus):
        d = {
            "k": "status",
            "tick": msg.tick,
            "robots": list(msg.robot_ids),
            "agents": list(msg.agents),
            "ticks_per_s": msg.ticks_per_s,
            "clock": msg.clock,
            "drops": dict(msg.drops),
            "p50": msg.tick_ms_p50,
            "p99": msg.tick_ms_p99,
            "epoch": msg.epoch,
        }
    elif isinstance(msg, _m.ObserverProgress):
        d = {"k": "progress", "rows": {int(r): int(n) for r, n in msg.rows.items()}}
    elif isinstance(msg, _m.ServedConfig):
        d = {"k": "config", "tables": msg.tables, "sha256": msg.sha256}
    else:
        raise TypeError(f"not a message: {type(msg).__name__}")
    d["v"] = PROTOCOL_VERSION
    return packb(d)


def decode(
    payload: bytes,
    kind: str,
    *,
    robot_id: int | None = None,
    robot_ids: tuple[int, ...] | None = None,
) -> object:
    """Decode a payload expected to be a message of `kind`.

    `robot_id` (messages on ``robot/<id>/...`` keys) or `robot_ids` (an agent's registered
    robots, for sense and act) must match what the message says.
    """
    try:
        d = unpackb(bytes(payload))
    except Exception as exc:  # msgpack raises many types on garbage
        raise MessageError("undecodable", f"{kind}: {type(exc).__name__}: {exc}") from None
    if not isinstance(d, dict):
        raise MessageError("wrong-type", f"{kind}: payload is {type(d).__name__}, not a map")
    if d.get("v") != PROTOCOL_VERSION:
        raise MessageError(
            "wrong-version", f"{kind}: protocol version {d.get('v')!r}, expected {PROTOCOL_VERSION}"
        )
    if d.get("k") != kind:
        raise MessageError("wrong-kind", f"expected a {kind} message, got {d.get('k')!r}")
    try:
        return _DECODERS[kind](d, robot_id, robot_ids)
    except MessageError:
        raise
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise MessageError("bad-field", f"{kind}: {type(exc).__name__}: {exc}") from None


def _int(d: dict, key: str, lo: int = 0, hi: int = 2**62) -> int:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v < hi:
        raise MessageError("bad-field", f"{key} must be an integer in [{lo}, {hi}), got {v!r}")
    return v


def _float(d: dict, key: str, *, allow_nan: bool = False) -> float:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MessageError("bad-field", f"{key} must be a number, got {type(v).__name__}")
    if not _math.isfinite(v) and not (allow_nan and _math.isnan(v)):
        raise MessageError("non-finite", f"{key} is {v!r}")
    return float(v)


def _robots(d: dict, expected: tuple[int, ...] | None) -> tuple[int, ...]:
    r = d["robots"]
    if expected is not None and isinstance(r, list) and len(r) == len(expected):
        expected = tuple(expected)
        if tuple(r) == expected:
            # the common case, in one comparison: the agent's own (validated) ids; returning
            # them, not `r`, keeps a value-equal bool or float out of the message
            return expected
    if (
        not isinstance(r, list)
        or not 0 < len(r) <= MAX_ROBOTS_PER_MESSAGE
        or not all(
            isinstance(x, int) and not isinstance(x, bool) and 0 <= x < MAX_ROBOT_ID for x in r
        )
    ):
        raise MessageError("bad-field", "robots must be a non-empty list of robot ids")
    ids = tuple(r)
    if expected is not None and ids != tuple(expected):
        raise MessageError(
            "wrong-robot",
            f"message for robots {ids[:8]}..., the key's agent hosts {tuple(expected)[:8]}...",
        )
    return ids


def _array(
    d: dict,
    key: str,
    dtype: str,
    shape: tuple[int, ...],
    *,
    finite: bool = True,
    nan_ok: bool = False,
) -> _np.ndarray:
    raw = d[key]
    if not isinstance(raw, _BYTES):
        raise MessageError("bad-field", f"{key} must be bytes")
    wire, native = _DTYPES[dtype]
    size = wire.itemsize * _math.prod(shape)
    if len(raw) != size:
        raise MessageError(
            "wrong-shape", f"{key} holds {len(raw)} bytes, expected {size} for shape {shape}"
        )
    a = _copy(raw, wire, native).reshape(shape)
    if finite and native.kind == "f":
        # one reduction on the common path: a sum is finite only if every term is (an
        # overflowing sum of huge finite values falls through to the exact check)
        if nan_ok:
            bad = bool(_np.isinf(a).any())
        else:
            bad = not _math.isfinite(_sum(a, None)) and not bool(_np.isfinite(a).all())
        if bad:
            raise MessageError("non-finite", f"{key} has non-finite values")
    return a


def _robot(d: dict, expected: int | None) -> int:
    rid = _int(d, "robot", 0, MAX_ROBOT_ID)
    if expected is not None and rid != expected:
        raise MessageError("wrong-robot", f"message for robot {rid} on robot {expected}'s key")
    return rid


def _floats(d: dict, key: str, size: int, exact: int) -> _np.ndarray:
    """The float64 buffer `key` of `size` values, a writable native-order copy whose first
    `exact` values must be finite and the rest finite or NaN (position and pose rows of robots
    they do not concern)."""
    raw = d[key]
    if not isinstance(raw, _BYTES):
        raise MessageError("bad-field", f"{key} must be bytes")
    if len(raw) != 8 * size:
        raise MessageError("wrong-shape", f"{key} holds {len(raw)} bytes, expected {8 * size}")
    a = _copy(raw, _F8, _F8N)
    head = a[:exact] if exact < size else a
    # one reduction on the common path, as in `_array`
    if not _math.isfinite(_sum(head)) and not bool(_np.isfinite(head).all()):
        raise MessageError("non-finite", f"{key} has non-finite values")
    if exact < size and bool(_np.isinf(a[exact:]).any()):
        raise MessageError("non-finite", f"{key} has infinite values")
    return a


def _sense(d: dict, _rid: int | None, rids: tuple[int, ...] | None) -> _m.Sense:
    ids = _robots(d, rids)
    k = len(ids)
    layout = _int(d, "layout", 0, 4)
    size = 10 * k + (2 * k if layout & _XY else 0) + (3 * k if layout & _POSE else 0)
    a = _floats(d, "f", size, 10 * k)
    xy = pose = None
    at = 10 * k
    if layout & _XY:
        xy = a[at : at + 2 * k].reshape(k, 2)
        at += 2 * k
    if layout & _POSE:
        pose = a[at : at + 3 * k].reshape(k, 3)
    return _m.Sense(
        _int(d, "tick"), ids, a[: 8 * k].reshape(k, 8), a[8 * k : 9 * k], a[9 * k : 10 * k], xy,
        _int(d, "inc"), pose,
    )  # fmt: skip


def _act(d: dict, _rid: int | None, rids: tuple[int, ...] | None) -> _m.Act:
    ids = _robots(d, rids)
    k = len(ids)
    placing = d["place"]
    if not isinstance(placing, bool):
        raise MessageError("bad-field", "place must be a boolean")
    f = _floats(d, "f", 5 * k if placing else 2 * k, 2 * k)
    raw = d["i"]
    if not isinstance(raw, _BYTES) or len(raw) != 16 * k:
        raise MessageError("wrong-shape", f"i must hold {16 * k} bytes")
    ints = _copy(raw, _I8, _I8N)
    step = ints[k:]
    if not placing and _min(step, initial=0) < 0:
        raise MessageError("bad-field", "a negative step is only for an act that places")
    done = d["done"]
    if not isinstance(done, _BYTES):
        raise MessageError("bad-field", "done must be bytes")
    if len(done) != k:
        raise MessageError("wrong-shape", f"done holds {len(done)} bytes, expected {k}")
    return _m.Act(
        _int(d, "tick"), ids, f[: 2 * k].reshape(k, 2), ints[:k], step,
        _np.frombuffer(done, dtype=_U1).astype(bool),  # a copy: any nonzero byte is True
        f[2 * k :].reshape(k, 3) if placing else None,
    )  # fmt: skip


def _eval(d: dict, rid: int | None, _rids: tuple[int, ...] | None) -> _m.EvalReport:
    outcome = d["outcome"]
    if outcome not in ("first", "accepted", "rejected"):
        raise MessageError("bad-field", f"outcome {outcome!r}")
    if not isinstance(d["restarted"], bool):
        raise MessageError("bad-field", "restarted must be a boolean")
    return _m.EvalReport(
        _robot(d, rid),
        _int(d, "evaluation"),
        _int(d, "tick"),
        _float(d, "fitness"),
        _float(d, "parent_fitness", allow_nan=True),
        _float(d, "sigma"),
        outcome,
        d["restarted"],
        _int(d, "restarts"),
        _int(d, "sms_count", -1),
    )


def _trace(d: dict, rid: int | None, _rids: tuple[int, ...] | None) -> _m.TraceMessage:
    raw = d["cells"]
    if not isinstance(raw, bytes) or len(raw) % 2:
        raise MessageError("wrong-shape", "cells must be uint16 bytes")
    cells = _array(d, "cells", "<u2", (len(raw) // 2,))
    steps = _array(d, "steps", "<u2", cells.shape)
    end = d["end"]
    if not isinstance(end, list) or len(end) != 3:
        raise MessageError("wrong-shape", "end must be [x, y, heading]")
    x, y, h = (_float({"e": e}, "e") for e in end)
    if not isinstance(d["goal"], bool):
        raise MessageError("bad-field", "goal must be a boolean")
    path_xy = None
    if "path_xy" in d:
        raw = d["path_xy"]
        if not isinstance(raw, bytes) or len(raw) % 8:
            raise MessageError("wrong-shape", "path_xy must be float32 (x, y) pairs")
        path_xy = _array(d, "path_xy", "<f4", (len(raw) // 8, 2))
    return _m.TraceMessage(
        _robot(d, rid),
        _int(d, "evaluation"),
        _int(d, "tick"),
        cells,
        steps,
        (x, y),
        h,
        _float(d, "goal_distance"),
        d["goal"],
        _float(d, "path"),
        path_xy,
    )


def _clusters(d: dict, rid: int | None, _rids: tuple[int, ...] | None) -> _m.SmsTrace:
    raw = d["clusters"]
    if not isinstance(raw, bytes) or len(raw) % 2:
        raise MessageError("wrong-shape", "clusters must be uint16 bytes")
    clusters = _array(d, "clusters", "<u2", (len(raw) // 2,))
    counts_raw = d["counts"]
    if not isinstance(counts_raw, bytes) or len(counts_raw) % 8:
        raise MessageError("wrong-shape", "counts must be int64 bytes")
    p = len(counts_raw) // 8
    counts = _array(d, "counts", "<i8", (p,))
    dim = _int(d, "dim", 1, 4096)
    centroids = _array(d, "centroids", "<f4", (p, dim))
    inherited = _int(d, "inherited", 0, p)
    if len(clusters) and int(clusters.max()) >= p:
        raise MessageError("bad-field", f"a cluster index beyond the table's {p} states")
    return _m.SmsTrace(
        _robot(d, rid), _int(d, "evaluation"), clusters, centroids, counts, inherited
    )


def _sms(d: dict, rid: int | None, _rids: tuple[int, ...] | None) -> _m.SmsShare:
    if not isinstance(d["table"], bytes):
        raise MessageError("bad-field", "table must be bytes")
    return _m.SmsShare(_robot(d, rid), _int(d, "evaluation"), d["table"])


def _snapshot(d: dict, _rid: int | None, _rids: tuple[int, ...] | None) -> _m.WorldSnapshot:
    ids = _robots(d, None)
    k = len(ids)
    readings = _array(d, "readings", "<f4", (k, 8)) if "readings" in d else None
    return _m.WorldSnapshot(
        _int(d, "tick"),
        ids,
        _array(d, "xy", "<f8", (k, 2)),
        _array(d, "heading", "<f8", (k,)),
        readings,
    )


def _status(d: dict, _rid: int | None, _rids: tuple[int, ...] | None) -> _m.WorldStatus:
    robots = tuple(d["robots"]) if d["robots"] else ()
    if not all(isinstance(r, int) for r in robots):
        raise MessageError("bad-field", "robots must be integers")
    drops = d["drops"]
    if not isinstance(drops, dict) or not all(isinstance(v, int) for v in drops.values()):
        raise MessageError("bad-field", "drops must map kinds to counts")
    agents = tuple(str(a) for a in d["agents"])
    return _m.WorldStatus(
        _int(d, "tick"),
        robots,
        agents,
        _float(d, "ticks_per_s"),
        str(d["clock"]),
        {str(k): v for k, v in drops.items()},
        _float(d, "p50"),
        _float(d, "p99"),
        _int(d, "epoch"),
    )


def _progress(d: dict, _rid: int | None, _rids: tuple[int, ...] | None) -> _m.ObserverProgress:
    rows = d["rows"]
    if not isinstance(rows, dict) or not all(
        isinstance(r, int) and isinstance(n, int) and not isinstance(n, bool)
        for r, n in rows.items()
    ):
        raise MessageError("bad-field", "rows must map robot ids to counts")
    return _m.ObserverProgress(dict(rows))


def _config(d: dict, _rid: int | None, _rids: tuple[int, ...] | None) -> _m.ServedConfig:
    tables, sha = d["tables"], d["sha256"]
    if not isinstance(tables, dict) or not all(isinstance(k, str) for k in tables):
        raise MessageError("bad-field", "config: tables must map names to tables")
    if not isinstance(sha, str) or _m.config_hash(tables) != sha:
        raise MessageError("bad-field", "config: its hash does not match its tables")
    return _m.ServedConfig(tables, sha)


_DECODERS = {
    "sense": _sense,
    "act": _act,
    "eval": _eval,
    "trace": _trace,
    "clusters": _clusters,
    "sms": _sms,
    "snapshot": _snapshot,
    "status": _status,
    "progress": _progress,
    "config": _config,
}
