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
