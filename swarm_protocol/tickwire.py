"""The two per-tick messages, sense and act, read and written by compiled code.

Every tick each agent process decodes a sense and encodes an act, and the world decodes an act
and encodes a sense per agent. In a swarm each does so with caches the other processes have
flushed, where a turn costs about what its *number* of calls costs: 15-40 us for each numpy
call, 3-10 us for each Python one (docs/results/benchmarks.md, "a swarm agent's turn with cold
caches"). `codec.decode` of a one-robot sense makes about twenty; here it is one call.

The wire format is the codec's (msgpack maps, arrays as little-endian bytes), and the codec stays
its definition:

- A **reader** (`SenseReader`, `ActReader`) walks the map in one kernel. It accepts exactly the
  messages the codec would accept and decode to the same numbers, written into the reader's own
  arrays; it declines any other (an unknown or repeated key, a key or value of a form it does
  not know, a placement act, anything out of range or non-finite), and then `codec.decode` reads
  the message again, so a bad one is refused with the codec's error, and an odd but valid one
  (a robot id sent as a float) is still read. The message it returns holds views of the
  reader's arrays: valid until its next read. Its callers are done with a message within their
  turn (the agent acts on it, the world takes the act into its own arrays).
- A **writer** (`SenseWriter`, `ActWriter`) fills a template: the msgpack bytes of the message
  built once from the codec's parts, in which only the tick, the incarnation and the arrays'
  bytes change. Ticks are written as msgpack uint64 (fixed width, so the template does not
  move), which any msgpack reader reads as the same integer. It writes into one buffer, reused
  (a Zenoh put copies its payload). Anything the template does not fit (another robot count,
  a placement, an array of another dtype or layout) is encoded by `codec.encode`.

Readers rely on the wire order being the machine's (little-endian); elsewhere they always
decline and writers always fall back, which is the codec's path.
"""

from __future__ import annotations

import sys

import numpy as np

from swarm_protocol import PROTOCOL_VERSION, codec
from swarm_protocol.compiled import direct, kernel
from swarm_protocol.messages import Act, Sense

_NATIVE = sys.byteorder == "little"
_new_tuple = tuple.__new__
_SENSE, _ACT = 0, 1
# the fields a reader records for each key: its value's form, then two numbers (an integer's
# value; or a string's, bin's or array's offset and length)
_INT, _BOOL, _STR, _BIN, _ARR = 1, 2, 3, 4, 5


def _code(key: str) -> int:
    """A key of up to 7 ASCII bytes as one integer: its length, then its bytes."""
    raw = key.encode()
    return len(raw) << 56 | int.from_bytes(raw, "little")


# the keys of the two messages (codec.encode); a key's slot in the reader's field table is its
# place here
_KEYS = tuple(_code(key) for key in ("k", "tick", "robots", "inc", "layout", "f", "v", "i",
                                      "done", "place"))  # fmt: skip
_SENSE_KEYS = 0b0001111111  # k tick robots inc layout f v
_ACT_KEYS = 0b1111100111  # k tick robots f v i done place
_WORD_SENSE = int.from_bytes(b"sense", "little")
_WORD_ACT = int.from_bytes(b"act", "little")
_NO = (0, 0, 0, 0)


@kernel("UniTuple(i8, 4)(Bytes(uint8, 1, 'C', readonly=True), i8, i8[::1], i8[:, ::1],"
        " f8[::1], i8[::1], b1[::1])")  # fmt: skip
def _read(buf, kind, ids, fields, floats, ints, done):
    """Read a sense (`kind` 0) or an act (1) for the robots `ids` into `floats`, `ints` and
    `done`; returns (1, tick, incarnation, layout), or (0, 0, 0, 0) to decline."""
    n = len(buf)
    if n < 1 or buf[0] & 0xF0 != 0x80:  # a fixmap
        return _NO
    entries = buf[0] & 0x0F
    p = 1
    seen = 0
    for _ in range(entries):
        # the key: a fixstr of 1 to 7 bytes
        if p >= n:
            return _NO
        b = np.int64(buf[p])
        if b < 0xA1 or b > 0xA7:
            return _NO
        ln = b - 0xA0
        if p + 1 + ln > n:
            return _NO
        code = ln << 56
        for j in range(ln):
            code |= np.int64(buf[p + 1 + j]) << (8 * j)
        p += 1 + ln
        slot = -1
        for s in range(len(_KEYS)):
            if code == _KEYS[s]:
                slot = s
        if slot < 0:
            return _NO
        if seen & (1 << slot):
            return _NO
        seen |= 1 << slot
        # the value
        if p >= n:
            return _NO
        b = np.int64(buf[p])
        if b <= 0x7F:  # a positive fixint
            form, a, ln = _INT, b, 0
            p += 1
        elif 0xCC <= b <= 0xCF:  # uint 8, 16, 32, 64, big-endian
            width = 1 << (b - 0xCC)
            if p + 1 + width > n or (width == 8 and buf[p + 1] & 0xC0):  # < 2 ** 62 only
                return _NO
            a = 0
            for j in range(width):
                a = (a << 8) | np.int64(buf[p + 1 + j])
            form, ln = _INT, 0
            p += 1 + width
        elif b == 0xC2 or b == 0xC3:
            form, a, ln = _BOOL, b - 0xC2, 0
            p += 1
        elif 0xA0 <= b <= 0xBF:  # a fixstr
            form, a, ln = _STR, p + 1, b - 0xA0
            p += 1 + ln
        elif 0xC4 <= b <= 0xC6:  # bin 8, 16, 32
            width = 1 << (b - 0xC4)
            if p + 1 + width > n:
                return _NO
            ln = 0
            for j in range(width):
                ln = (ln << 8) | np.int64(buf[p + 1 + j])
            form, a = _BIN, p + 1 + width
            p = a + ln
        elif 0x90 <= b <= 0x9F or b == 0xDC:  # a fixarray or array 16: of the robot ids
            if b == 0xDC:
                if p + 3 > n:
                    return _NO
                ln = (np.int64(buf[p + 1]) << 8) | np.int64(buf[p + 2])
                p += 3
            else:
                ln = b - 0x90
                p += 1
            if ln != ids.shape[0]:
                return _NO
            for j in range(ln):
                if p >= n:
                    return _NO
                e = np.int64(buf[p])
                if e <= 0x7F:
                    v = e
                    p += 1
                elif 0xCC <= e <= 0xCF:
                    width = 1 << (e - 0xCC)
                    if p + 1 + width > n or (width == 8 and buf[p + 1] & 0x80):
                        return _NO
                    v = 0
                    for q in range(width):
                        v = (v << 8) | np.int64(buf[p + 1 + q])
                    p += 1 + width
                else:
                    return _NO
                if v != ids[j]:
                    return _NO
            form, a = _ARR, 0
        else:
            return _NO
        if p > n:
            return _NO
        fields[slot, 0] = form
        fields[slot, 1] = a
        fields[slot, 2] = ln
    if p != n:  # trailing data
        return _NO
    # the message: its keys, kind and version, then its fields
    k = ids.shape[0]
    if seen != (_SENSE_KEYS if kind == _SENSE else _ACT_KEYS):
        return _NO
    if fields[6, 0] != _INT or fields[6, 1] != PROTOCOL_VERSION or fields[1, 0] != _INT:
        return _NO
    if fields[0, 0] != _STR or fields[0, 2] != (5 if kind == _SENSE else 3):
        return _NO
    word = 0
    for j in range(fields[0, 2]):
        word |= np.int64(buf[fields[0, 1] + j]) << (8 * j)
    if word != (_WORD_SENSE if kind == _SENSE else _WORD_ACT) or fields[2, 0] != _ARR:
        return _NO
    if kind == _SENSE:
        if fields[3, 0] != _INT or fields[4, 0] != _INT or fields[4, 1] > 3:
            return _NO
        layout = fields[4, 1]
        size = 10 * k + (2 * k if layout & 1 else 0) + (3 * k if layout & 2 else 0)
        if fields[5, 0] != _BIN or fields[5, 2] != 8 * size or floats.shape[0] < size:
            return _NO
        raw = floats.view(np.uint8)
        at = fields[5, 1]
        for j in range(8 * size):
            raw[j] = buf[at + j]
        for j in range(10 * k):  # readings, translation, rotation: finite
            if not np.isfinite(floats[j]):
                return _NO
        for j in range(10 * k, size):  # position and start pose: finite or NaN
            if np.isinf(floats[j]):
                return _NO
        return (1, fields[1, 1], fields[3, 1], layout)
    if fields[9, 0] != _BOOL or fields[9, 1] != 0:  # a placement: the codec's
        return _NO
    if fields[5, 0] != _BIN or fields[5, 2] != 16 * k or floats.shape[0] < 2 * k:
        return _NO
    if fields[7, 0] != _BIN or fields[7, 2] != 16 * k or ints.shape[0] < 2 * k:
        return _NO
    if fields[8, 0] != _BIN or fields[8, 2] != k or done.shape[0] < k:
        return _NO
    for raw, at in ((floats.view(np.uint8), fields[5, 1]), (ints.view(np.uint8), fields[7, 1])):
        for j in range(16 * k):
            raw[j] = buf[at + j]
    for j in range(2 * k):
        if not np.isfinite(floats[j]):
            return _NO
    for j in range(k, 2 * k):  # a negative step is only for an act that places
        if ints[j] < 0:
            return _NO
    at = fields[8, 1]
    for j in range(k):
        done[j] = buf[at + j] != 0
    return (1, fields[1, 1], 0, 0)


class _Reader:
    def __init__(self, robot_ids: tuple[int, ...], floats: int, ints: int) -> None:
        self.robot_ids = tuple(robot_ids)
        k = len(self.robot_ids)
        self._ids = np.array(self.robot_ids, dtype=np.int64)
        self._fields = np.zeros((10, 3), dtype=np.int64)
        self._floats = np.zeros(floats * k)
        self._ints = np.zeros(ints * k, dtype=np.int64)
        self._done = np.zeros(k if ints else 0, dtype=bool)
        # loaded (or compiled) now, not mid-run; called without numba's dispatch
        # (`compiled.direct`), 0.5 us of every read: its arguments are this reader's own
        # arrays, of the signature's types, and a payload of type bytes (`read` checks)
        self._read = direct(_read()) if _NATIVE else None


class SenseReader(_Reader):
    """An agent's senses, for its robots `robot_ids` (module docstring)."""

    def __init__(self, robot_ids: tuple[int, ...]) -> None:
        super().__init__(robot_ids, 15, 0)
        k, f = len(self.robot_ids), self._floats
        self._views = []  # per layout: readings, translation, rotation, position, start pose
        for layout in range(4):
            at, xy, pose = 10 * k, None, None
            if layout & 1:
                xy = f[at : at + 2 * k].reshape(k, 2)
                at += 2 * k
            if layout & 2:
                pose = f[at : at + 3 * k].reshape(k, 3)
            self._views.append(
                (f[: 8 * k].reshape(k, 8), f[8 * k : 9 * k], f[9 * k : 10 * k], xy, pose)
            )

    def read(self, payload: bytes) -> Sense:
        """The sense in `payload`; raises `MessageError` as `codec.decode` does."""
        if self._read is not None and type(payload) is bytes:
            ok, tick, inc, layout = self._read(
                payload, _SENSE, self._ids, self._fields, self._floats, self._ints, self._done
            )
            if ok:
                return self.sense_of(tick, inc, layout)
        sense = codec.decode(payload, "sense", robot_ids=self.robot_ids)
        assert isinstance(sense, Sense)
        return sense

    def sense_of(self, tick: int, incarnation: int, layout: int) -> Sense:
        """The sense the kernel last read into this reader's arrays (it returned `tick`,
        `incarnation` and `layout`), for code that calls the kernel itself
        (`robot_agent.turn`)."""
        readings, trans, rot, xy, pose = self._views[layout]
        # the named tuple built without its Python-level __new__ (a frame less)
        return _new_tuple(Sense, (
            tick, self.robot_ids, readings, trans, rot, xy, incarnation, pose, PROTOCOL_VERSION,
        ))  # fmt: skip


class ActReader(_Reader):
    """The world's reader of one agent's acts, for its robots `robot_ids` (module docstring)."""

    def __init__(self, robot_ids: tuple[int, ...]) -> None:
        super().__init__(robot_ids, 2, 2)
        k = len(self.robot_ids)
        self._commands = self._floats.reshape(k, 2)
        self._evaluation, self._step = self._ints[:k], self._ints[k:]
        # an act whose commands are this array was read into this reader's own arrays: they
        # are of the act's types and layouts (`WorldLoop.take_act`, unchecked)
        self.own_commands = self._commands

    def read(self, payload: bytes) -> Act:
        """The act in `payload`; raises `MessageError` as `codec.decode` does."""
        if self._read is not None and type(payload) is bytes:
            ok, tick, _, _ = self._read(
                payload, _ACT, self._ids, self._fields, self._floats, self._ints, self._done
            )
            if ok:
                return _new_tuple(Act, (
                    tick, self.robot_ids, self._commands, self._evaluation, self._step,
                    self._done, None, PROTOCOL_VERSION,
                ))  # fmt: skip
        act = codec.decode(payload, "act", robot_ids=self.robot_ids)
        assert isinstance(act, Act)
        return act


# -- writers ----------------------------------------------------------------------------------
class _Slot:
    """A template's variable part: a uint64 (`n` None) or the bytes of a bin of `n` bytes."""

    def __init__(self, n: int | None = None) -> None:
        self.n = n


def _template(items: list[tuple[str, object]]) -> tuple[bytearray, np.ndarray]:
    """The msgpack bytes of the map `items`, built from msgpack's own encoding of each part,
    and the offsets of its `_Slot` values' bytes."""
    out = bytearray([0x80 | len(items)])  # a fixmap
    at = []
    for key, value in items:
        out += codec.packb(key)
        if isinstance(value, _Slot):
            if value.n is None:
                out += b"\xcf"  # uint 64
                at.append(len(out))
                out += bytes(8)
            else:
                out += codec.packb(bytes(value.n))[: -value.n]  # the bin's header
                at.append(len(out))
                out += bytes(value.n)
        else:
            out += codec.packb(value)
    return out, np.array(at, dtype=np.int64)


@kernel("b1(u1[::1], i8[::1], i8, f8[:, ::1], i8[::1], i8[::1], b1[::1])")
def _write_act(out, at, tick, commands, evaluation, step, done):
    """Fill an act's template (slots: tick, f, i, done, the last) for as many robots as
    `done` has; False (writing nothing) if the arrays do not fit it."""
    k = done.shape[0]
    if (
        tick < 0 or commands.shape[0] != k or commands.shape[1] != 2 or evaluation.shape[0] != k
        or step.shape[0] != k or at[3] + k != out.shape[0]
    ):  # fmt: skip
        return False
    t = tick
    for j in range(8):  # uint 64, big-endian
        out[at[0] + 7 - j] = t & 0xFF
        t >>= 8
    parts = (
        (at[1], commands.reshape(-1).view(np.uint8)), (at[2], evaluation.view(np.uint8)),
        (at[2] + 8 * k, step.view(np.uint8)), (at[3], done.view(np.uint8)),
    )  # fmt: skip
    for p, raw in parts:
        for j in range(raw.shape[0]):
            out[p + j] = raw[j]
    return True


@kernel("b1(u1[::1], i8[::1], i8, i8, i8[::1], f8[:, ::1], f8[::1], f8[::1], f8[:, ::1],"
        " f8[:, ::1])")  # fmt: skip
def _write_sense(out, at, tick, inc, slots, readings, trans, rot, xy, pose):
    """Fill a sense's template (slots: tick, inc, f, the last) with the rows `slots` of the
    arrays of N robots: readings (N, 8), translation and rotation (N,), the position (N, 2)
    and the start pose (N, 3), each of these two (0, ...) where the template has no room for
    it. The parts go one after the other, each in the order of `slots`. False (writing
    nothing) if they do not fit it."""
    k, n = slots.shape[0], trans.shape[0]
    size = 10 * k + (2 * k if xy.shape[0] else 0) + (3 * k if pose.shape[0] else 0)
    if (
        tick < 0 or inc < 0 or readings.shape[0] != n or readings.shape[1] != 8
        or rot.shape[0] != n or (xy.shape[0] != n and xy.shape[0] != 0) or xy.shape[1] != 2
        or (pose.shape[0] != n and pose.shape[0] != 0) or pose.shape[1] != 3
        or at[2] + 8 * size != out.shape[0]
    ):  # fmt: skip
        return False
    for j in range(k):
        if slots[j] < 0 or slots[j] >= n:
            return False
    for p, value in ((at[0], tick), (at[1], inc)):  # uint 64, big-endian
        t = value
        for j in range(8):
            out[p + 7 - j] = t & 0xFF
            t >>= 8
    p = at[2]
    parts = (  # the bytes of each part, and of one robot's row of it (an absent part: none)
        (readings.reshape(-1).view(np.uint8), 64), (trans.view(np.uint8), 8),
        (rot.view(np.uint8), 8), (xy.reshape(-1).view(np.uint8), 16),
        (pose.reshape(-1).view(np.uint8), 24),
    )  # fmt: skip
    for raw, row in parts:
        if raw.shape[0] == 0:
            continue
        for j in range(k):
            at_row = slots[j] * row
            for b in range(row):
                out[p + b] = raw[at_row + b]
            p += row
    return True


class ActWriter:
    """An agent's acts as payloads, for its robots `robot_ids` (module docstring).

    The payload `write` returns is the writer's own buffer, valid until its next write."""

    def __init__(self, robot_ids: tuple[int, ...]) -> None:
        self.robot_ids = tuple(robot_ids)
        k = len(self.robot_ids)
        self._buf, self._at = _template([
            ("k", "act"), ("v", PROTOCOL_VERSION), ("tick", _Slot()),
            ("robots", list(self.robot_ids)), ("place", False), ("f", _Slot(16 * k)),
            ("i", _Slot(16 * k)), ("done", _Slot(k)),
        ])  # fmt: skip
        self._out = np.frombuffer(self._buf, dtype=np.uint8)
        self._write = _write_act() if _NATIVE else None

    def write(self, act: Act) -> bytes | bytearray:
        if (
            self._write is not None and act.place is None and type(act.tick) is int
            and act.robot_ids == self.robot_ids
        ):  # fmt: skip
            try:
                if self._write(
                    self._out, self._at, act.tick, act.commands, act.evaluation, act.step,
                    act.done,
                ):  # fmt: skip
                    return self._buf
            except (TypeError, OverflowError):  # another dtype or layout, a tick >= 2 ** 63
                pass
        return codec.encode(act)


class SenseWriter:
    """The world's senses to one agent as payloads, for its robots `robot_ids` (module
    docstring). The payload `write` returns is the writer's own buffer, valid until its next
    write."""

    def __init__(self, robot_ids: tuple[int, ...]) -> None:
        self.robot_ids = tuple(robot_ids)
        k = len(self.robot_ids)
        self._templates = []  # per layout (position 1, start pose 2): buffer, offsets, view
        for layout in range(4):
            size = 10 * k + (2 * k if layout & 1 else 0) + (3 * k if layout & 2 else 0)
            buf, at = _template([
                ("k", "sense"), ("v", PROTOCOL_VERSION), ("tick", _Slot()),
                ("robots", list(self.robot_ids)), ("inc", _Slot()), ("layout", layout),
                ("f", _Slot(8 * size)),
            ])  # fmt: skip
            self._templates.append((buf, at, np.frombuffer(buf, dtype=np.uint8)))
        self._no_xy, self._no_pose = np.zeros((0, 2)), np.zeros((0, 3))
        self._every = np.arange(k, dtype=np.int64)  # a sense's own rows, in order (`write`)
        self._write = _write_sense() if _NATIVE else None  # dispatched: checks its arguments
        self._rows = direct(self._write) if _NATIVE else None  # `write_rows`: unchecked

    def write(self, sense: Sense) -> bytes | bytearray:
        xy, pose = sense.xy, sense.start_pose
        if (
            self._write is not None and type(sense.tick) is int
            and type(sense.incarnation) is int and sense.robot_ids == self.robot_ids
        ):  # fmt: skip
            buf, at, out = self._templates[(xy is not None) | (pose is not None) << 1]
            try:
                # one row per robot (the kernel takes any rows, in the order of `_every`)
                if len(sense.translation_units) == len(self._every) and self._write(
                    out, at, sense.tick, sense.incarnation, self._every, sense.readings,
                    sense.translation_units, sense.rotation_deg,
                    self._no_xy if xy is None else xy, self._no_pose if pose is None else pose,
                ):  # fmt: skip
                    return buf
            except (TypeError, OverflowError):  # another dtype or layout, a tick >= 2 ** 63
                pass
        return codec.encode(sense)

    def write_rows(
        self, tick: int, incarnation: int, slots: np.ndarray, readings: np.ndarray,
        translation: np.ndarray, rotation: np.ndarray, xy: np.ndarray | None = None,
    ) -> bytearray | None:  # fmt: skip
        """The sense of the rows `slots` of a world's arrays (with no start pose): what
        `write` makes of ``WorldLoop.sense``'s sense of those slots, without making it; None
        where the template does not fit (then `write` a sense).

        Called without numba's dispatch (`compiled.direct`), for the world's loop: its
        arguments must be of the kernel's types and layouts, as the loop's arrays are
        (`world_server.shards` checks them after each step): int ticks, int64 `slots`, and
        C-contiguous float64 arrays, one row per robot of the World."""
        if self._rows is None:
            return None
        buf, at, out = self._templates[xy is not None]
        if self._rows(
            out, at, tick, incarnation, slots, readings, translation, rotation,
            self._no_xy if xy is None else xy, self._no_pose,
        ):  # fmt: skip
            return buf
        return None


def load() -> None:
    """Load (or compile) the readers' and writers' kernels now, before the first tick."""
    if _NATIVE:
        _read(), _write_act(), _write_sense()
