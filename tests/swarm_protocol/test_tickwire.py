"""The compiled readers and writers of the per-tick messages read and write exactly what the
codec does: the same messages from the same bytes, the same error for bad ones, and payloads
the codec decodes to the message written."""

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_protocol import PROTOCOL_VERSION, codec, tickwire
from swarm_protocol.errors import MessageError
from swarm_protocol.messages import Act, Sense
from swarm_protocol.tickwire import ActReader, ActWriter, SenseReader, SenseWriter

FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# every width msgpack gives a positive integer, at both ends, up to the codec's bound (2 ** 62)
TICKS = (0, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**62 - 1)


def _sense(k: int, layout: int, tick: int = 7, inc: int = 5, seed: int = 0) -> Sense:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-50, 50, (k, 2)) if layout & 1 else None
    pose = None
    if layout & 2:
        pose = rng.uniform(0, 6, (k, 3))
        pose[0] = np.nan  # rows of robots whose evaluation did not begin
    ids = tuple(range(10, 10 + k))
    return Sense(
        tick, ids, rng.random((k, 8)), rng.normal(size=k), rng.normal(size=k), xy, inc, pose
    )


def _act(k: int, tick: int = 7, seed: int = 0) -> Act:
    rng = np.random.default_rng(seed)
    return Act(
        tick, tuple(range(10, 10 + k)), rng.normal(size=(k, 2)),
        rng.integers(0, 2000, k), rng.integers(0, 2000, k), rng.random(k) < 0.5,
    )  # fmt: skip


def _same(a, b) -> bool:
    if type(a) is not type(b) or len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (
                isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.dtype == y.dtype
                and np.array_equal(x, y, equal_nan=True)
            ):  # fmt: skip
                return False
        elif x != y or type(x) is not type(y):
            return False
    return True


def _outcome(read, payload):
    """("ok", the message) or ("refused", the error's kind)."""
    try:
        return "ok", read(payload)
    except MessageError as err:
        return "refused", err.kind


def _agree(reader, kind, payload) -> None:
    """The reader's outcome on `payload` is the codec's."""
    got = _outcome(reader.read, payload)
    want = _outcome(lambda p: codec.decode(p, kind, robot_ids=reader.robot_ids), payload)
    assert got[0] == want[0], (got, want)
    assert _same(got[1], want[1]) if got[0] == "ok" else got[1] == want[1]


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("layout", [0, 1, 2, 3])
@pytest.mark.parametrize("tick", TICKS)
def test_senses_read_and_write_as_the_codec_does(k, layout, tick):
    sense = _sense(k, layout, tick=tick, inc=TICKS[-1 - TICKS.index(tick)])
    reader, writer = SenseReader(sense.robot_ids), SenseWriter(sense.robot_ids)
    for payload in (codec.encode(sense), bytes(writer.write(sense))):
        got = reader.read(payload)
        assert _same(got, codec.decode(payload, "sense", robot_ids=sense.robot_ids))
        assert _same(got, sense)
        assert got.readings.base is reader._floats  # the compiled path read it, not the codec
    assert len(writer.write(sense)) >= len(codec.encode(sense))  # ticks at full width


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("tick", TICKS)
def test_acts_read_and_write_as_the_codec_does(k, tick):
    act = _act(k, tick=tick, seed=tick % 97)
    reader, writer = ActReader(act.robot_ids), ActWriter(act.robot_ids)
    for payload in (codec.encode(act), bytes(writer.write(act))):
        got = reader.read(payload)
        assert _same(got, codec.decode(payload, "act", robot_ids=act.robot_ids))
        assert _same(got, act)
        assert got.commands.base is reader._floats


def test_a_reader_reads_every_message_into_its_own_arrays():
    """What a read returns is valid until the next read, which writes the same arrays."""
    reader = SenseReader((10,))
    first = reader.read(codec.encode(_sense(1, 0, tick=1, seed=1)))
    kept = first.readings.copy()
    second = reader.read(codec.encode(_sense(1, 0, tick=2, seed=2)))
    assert second.readings is first.readings
    assert not np.array_equal(first.readings, kept)  # overwritten by the second read
    assert (first.tick, second.tick) == (1, 2)


def test_a_writer_reuses_its_buffer_and_each_payload_decodes_to_its_act():
    writer = ActWriter((10, 11))
    one = writer.write(_act(2, tick=1, seed=1))
    copy = bytes(one)
    two = writer.write(_act(2, tick=2, seed=2))
    assert two is one and bytes(two) != copy
    assert _same(codec.decode(copy, "act", robot_ids=(10, 11)), _act(2, tick=1, seed=1))


def _payloads():
    """Valid payloads of both kinds, each from the codec and from the writers."""
    out = []
    for layout in range(4):
        s = _sense(2, layout, tick=300)
        out += [("sense", codec.encode(s)), ("sense", bytes(SenseWriter(s.robot_ids).write(s)))]
    a = _act(2, tick=300)
    out += [("act", codec.encode(a)), ("act", bytes(ActWriter(a.robot_ids).write(a)))]
    return out


PAYLOADS = _payloads()
READERS = {"sense": SenseReader((10, 11)), "act": ActReader((10, 11))}


@FUZZ
@given(
    which=st.integers(0, len(PAYLOADS) - 1),
    edits=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=3),
    cut=st.integers(-3, 3),
)
def test_a_corrupted_message_reads_as_the_codec_reads_it(which, edits, cut):
    """Bytes changed anywhere (headers, keys, lengths, numbers), then cut short or extended: the
    reader refuses with the codec's error or reads the codec's message."""
    kind, payload = PAYLOADS[which]
    data = bytearray(payload)
    for at, value in edits:
        data[at % len(data)] = value
    data = data[: len(data) + cut] if cut < 0 else data + bytes(cut)
    _agree(READERS[kind], kind, bytes(data))


def _packed(kind: str, **change) -> bytes:
    """A valid message's map with some entries changed (None: removed), packed by msgpack."""
    msg = _sense(2, 3) if kind == "sense" else _act(2)
    d = msgpack.unpackb(codec.encode(msg), raw=False)
    for key, value in change.items():
        if value is None:
            d.pop(key)
        else:
            d[key] = value
    return codec.packb(d)


@pytest.mark.parametrize("kind", ["sense", "act"])
@pytest.mark.parametrize(
    "change",
    [
        {"robots": [10.0, 11.0]},  # equal to the ids: the codec reads it
        {"robots": [10, 12]},
        {"robots": [10]},
        {"robots": [10, 11, 12]},
        {"tick": -1},
        {"tick": 2**62},
        {"tick": True},
        {"tick": 7.0},
        {"v": PROTOCOL_VERSION + 1},
        {"v": float(PROTOCOL_VERSION)},
        {"v": None},
        {"k": "snapshot"},
        {"k": b"sense"},
        {"extra": 1},  # unknown keys: the codec ignores them
        {"f": "not bytes"},
        {"f": b"\x00" * 8},
        {"f": None},
    ],
)
def test_odd_and_bad_fields_read_as_the_codec_reads_them(kind, change):
    _agree(READERS[kind], kind, _packed(kind, **change))


@pytest.mark.parametrize(
    "change",
    [{"layout": 4}, {"layout": 1}, {"layout": -1}, {"inc": -3}, {"inc": 2**62 - 1}],
)
def test_odd_and_bad_sense_fields_read_as_the_codec_reads_them(change):
    _agree(READERS["sense"], "sense", _packed("sense", **change))


@pytest.mark.parametrize(
    "change",
    [
        {"place": True},  # a placement act without place rows: refused
        {"place": 1},
        {"i": np.array([1, 2, 3, -4], "<i8").tobytes()},  # a negative step: refused
        {"done": b"\x02\x00"},  # any nonzero byte is True
        {"done": b"\x01"},
        {"done": None},
    ],
)
def test_odd_and_bad_act_fields_read_as_the_codec_reads_them(change):
    _agree(READERS["act"], "act", _packed("act", **change))


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("at", [0, 17, 19, 20, 22, 24, 28])  # readings ... start pose
def test_non_finite_numbers_read_as_the_codec_reads_them(value, at):
    """Readings and motion must be finite; the position and start pose finite or NaN."""
    s = _sense(2, 3)
    f = np.concatenate(
        [
            s.readings.ravel(),
            s.translation_units,
            s.rotation_deg,
            s.xy.ravel(),
            s.start_pose.ravel(),
        ]
    )
    f[at] = value
    _agree(READERS["sense"], "sense", _packed("sense", f=f.astype("<f8").tobytes()))


def test_a_placement_act_and_repeated_keys_are_read_by_the_codec():
    a = _act(2)._replace(place=np.array([[1.0, 2.0, 0.5], [np.nan] * 3]))
    _agree(READERS["act"], "act", codec.encode(a))
    _agree(READERS["act"], "act", bytes(ActWriter(a.robot_ids).write(a)))
    # a map whose last key repeats the first (msgpack keeps the last value)
    d = msgpack.unpackb(codec.encode(_act(2)), raw=False)
    body = b"".join(codec.packb(k) + codec.packb(v) for k, v in d.items())
    twice = bytes([0x80 | len(d) + 1]) + body + codec.packb("k") + codec.packb("act")
    _agree(READERS["act"], "act", twice)
    twice_bad = bytes([0x80 | len(d) + 1]) + body + codec.packb("k") + codec.packb("sense")
    _agree(READERS["act"], "act", twice_bad)


def _encoded(write, msg):
    """The payload's bytes, or the type of what the encoder raised."""
    try:
        return bytes(write(msg))
    except TypeError as err:  # msgpack cannot pack the value (a numpy integer)
        return type(err)


@pytest.mark.parametrize(
    "change",
    [
        {"tick": np.int64(7)},
        {"tick": 2**63},
        {"tick": True},
        {"commands": np.zeros((2, 2), np.float32)},
        {"commands": np.asfortranarray(np.arange(4.0).reshape(2, 2))},
        {"commands": np.zeros((3, 2))},
        {"evaluation": np.zeros(2, np.int32)},
        {"done": np.zeros(2, np.uint8)},
        {"robot_ids": (10, 12)},
        {"place": np.zeros((2, 3))},
    ],
)
def test_acts_the_template_does_not_fit_are_encoded_by_the_codec(change):
    act = _act(2)._replace(**change)
    assert _encoded(ActWriter((10, 11)).write, act) == _encoded(codec.encode, act)


@pytest.mark.parametrize(
    "change",
    [
        {"tick": np.int64(7)},
        {"tick": -1},
        {"incarnation": 2**63},
        {"readings": np.asfortranarray(np.ones((2, 8)))},
        {"readings": np.ones((2, 8), np.float32)},
        {"translation_units": np.zeros(3)},
        {"xy": np.zeros((1, 2))},
        {"robot_ids": (10,)},
    ],
)
def test_senses_the_template_does_not_fit_are_encoded_by_the_codec(change):
    sense = _sense(2, 1)._replace(**change)
    assert _encoded(SenseWriter((10, 11)).write, sense) == _encoded(codec.encode, sense)


def test_where_the_wire_order_is_not_the_machines_the_codec_reads_and_writes(monkeypatch):
    monkeypatch.setattr(tickwire, "_NATIVE", False)
    s, a = _sense(2, 3), _act(2)
    assert bytes(SenseWriter(s.robot_ids).write(s)) == codec.encode(s)
    assert bytes(ActWriter(a.robot_ids).write(a)) == codec.encode(a)
    reader = SenseReader(s.robot_ids)
    got = reader.read(codec.encode(s))
    assert _same(got, s) and got.readings.base is not reader._floats
    assert _same(ActReader(a.robot_ids).read(codec.encode(a)), a)


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("position", [False, True])
def test_a_sense_written_from_a_worlds_rows_is_the_sense_of_those_rows(k, position):
    """`write_rows` gathers the robots' rows of the world's arrays itself: the bytes are those
    `write` makes of the sense of the same rows, whichever slots they are, in their order."""
    n, rng = 9, np.random.default_rng(k)
    readings, trans, rot = rng.random((n, 8)), rng.normal(size=n), rng.normal(size=n)
    xy = rng.uniform(-50, 50, (n, 2))
    ids = tuple(range(10, 10 + k))
    writer = SenseWriter(ids)
    for slots in ([0, 1, 2][:k], [8, 3, 5][:k], [4, 4, 4][:k]):
        at = np.array(slots, np.int64)
        sense = Sense(
            TICKS[-1], ids, readings[at], trans[at], rot[at], xy[at] if position else None,
            2**56 + 3,
        )  # fmt: skip
        want = bytes(SenseWriter(ids).write(sense))
        got = writer.write_rows(
            TICKS[-1], 2**56 + 3, at, readings, trans, rot, xy if position else None
        )
        assert got is not None and bytes(got) == want
        assert _same(codec.decode(bytes(got), "sense", robot_ids=ids), sense)


@pytest.mark.parametrize(
    "slots, n_readings, tick",
    [([9], 9, 0), ([-1], 9, 0), ([0, 1], 9, 0), ([0], 8, 0), ([0], 9, -1)],
)
def test_rows_that_do_not_fit_a_template_write_nothing(slots, n_readings, tick):
    """A slot outside the world, another robot count, arrays of different lengths or a
    negative tick: `write_rows` declines, and the template is left as it was."""
    writer = SenseWriter((10,))
    n = 9
    before = bytes(writer.write_rows(3, 4, np.array([2], np.int64), np.ones((n, 8)),
                                     np.zeros(n), np.zeros(n)))  # fmt: skip
    got = writer.write_rows(
        tick, 4, np.array(slots, np.int64), np.ones((n_readings, 8)), np.zeros(n), np.zeros(n)
    )
    assert got is None
    assert bytes(writer._templates[0][0]) == before
