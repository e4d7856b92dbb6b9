"""Property-based fuzzing of every decoder and of the config and arena loaders: bad input
is always the project's own error, never a crash or a silently wrong value."""

import contextlib
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from swarm_protocol import codec
from swarm_protocol import messages as m
from swarm_protocol.config import build
from swarm_protocol.errors import ArenaError, ConfigError, MessageError
from swarm_protocol.keys import MAX_ROBOT_ID, Keys
from world_server.arena import parse_arena

KINDS = ("sense", "act", "eval", "trace", "clusters", "sms", "snapshot", "status")
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=200),
    lambda children: (
        st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=10), children, max_size=8)
    ),
    max_leaves=30,
)


def _valid(kind):
    k = 2
    ids = (3, 4)
    return {
        "sense": m.Sense(7, ids, np.ones((k, 8)), np.zeros(k), np.zeros(k)),
        "act": m.Act(
            7,
            ids,
            np.zeros((k, 2)),
            np.zeros(k, np.int64),
            np.zeros(k, np.int64),
            np.zeros(k, bool),
        ),
        "eval": m.EvalReport(3, 1, 7, 1.5, math.nan, 0.2, "accepted", False, 0, 40),
        "trace": m.TraceMessage(
            3,
            1,
            7,
            np.arange(5, dtype=np.uint16),
            np.arange(1, 6, dtype=np.uint16),
            (1.0, 2.0),
            0.5,
            30.0,
            False,
            100.0,
            np.arange(10, dtype=np.float32).reshape(5, 2),  # a recorded evaluation's path
        ),
        "clusters": m.SmsTrace(
            3,
            10,
            np.array([0, 1, 1, 2, 0], dtype=np.uint16),
            np.arange(30, dtype=np.float32).reshape(3, 10) / 30,
            np.array([4, 2, 1], dtype=np.int64),
            1,
        ),
        "sms": m.SmsShare(3, 1, b"table"),
        "snapshot": m.WorldSnapshot(
            7, ids, np.zeros((k, 2)), np.zeros(k), np.full((k, 8), 0.25, np.float32)
        ),
        "status": m.WorldStatus(7, ids, ("agent-3",), 50.0, "lockstep", {"undecodable": 2}),
    }[kind]


def _fields(msg) -> dict:
    """A message's fields: named tuples (the per-tick ones) or dataclasses."""
    return msg._asdict() if hasattr(msg, "_asdict") else vars(msg)


@pytest.mark.parametrize("kind", KINDS)
def test_valid_messages_round_trip(kind):
    msg = _valid(kind)
    back = codec.decode(
        codec.encode(msg),
        kind,
        robot_id=3 if kind in ("eval", "trace", "clusters", "sms") else None,
        robot_ids=(3, 4) if kind in ("sense", "act") else None,
    )
    assert type(back) is type(msg)
    for name, value in _fields(msg).items():
        other = getattr(back, name)
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, other)
        elif isinstance(value, float) and math.isnan(value):
            assert math.isnan(other)
        else:
            assert other == value


@FUZZ
@given(kind=st.sampled_from(KINDS), data=st.binary(max_size=600))
def test_random_bytes_never_escape_as_anything_but_a_message_error(kind, data):
    with contextlib.suppress(MessageError):
        codec.decode(data, kind, robot_id=3, robot_ids=(3, 4))


@FUZZ
@given(kind=st.sampled_from(KINDS), obj=msgpack_values)
def test_random_msgpack_structures_are_refused_cleanly(kind, obj):
    with pytest.raises(MessageError):
        codec.decode(codec.packb(obj), kind, robot_id=3, robot_ids=(3, 4))


@FUZZ
@given(
    kind=st.sampled_from(KINDS),
    key=st.sampled_from(
        [
            "tick",
            "robots",
            "robot",
            "readings",
            "cmd",
            "fitness",
            "cells",
            "end",
            "xy",
            "drops",
            "clusters",
            "counts",
            "centroids",
            "dim",
            "inherited",
            "path_xy",
            "v",
            "k",
            "f",  # the per-tick messages' own fields
            "i",
            "done",
            "place",
            "layout",
            "inc",
        ]
    ),
    value=msgpack_values,
)
def test_one_corrupted_field_is_refused_or_kept_valid(kind, key, value):
    d = codec.unpackb(codec.encode(_valid(kind)))
    if key not in d:
        return
    d[key] = value
    try:
        msg = codec.decode(codec.packb(d), kind, robot_id=3, robot_ids=(3, 4))
    except MessageError:
        return
    for name, v in _fields(msg).items():  # whatever got through is finite and well-shaped
        if isinstance(v, np.ndarray) and v.dtype.kind == "f" and name != "xy":
            assert np.isfinite(v).all()
        if isinstance(v, float) and name != "parent_fitness":
            assert math.isfinite(v)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_numbers_are_refused(bad):
    act = _valid("act")
    cmd = act.commands.copy()
    cmd[1, 0] = bad
    payload = codec.encode(m.Act(act.tick, act.robot_ids, cmd, act.evaluation, act.step, act.done))
    with pytest.raises(MessageError) as err:
        codec.decode(payload, "act", robot_ids=(3, 4))
    assert err.value.kind == "non-finite"


def test_the_optional_parts_of_traces_and_snapshots_may_be_absent():
    trace = m.TraceMessage(3, 1, 7, np.zeros(0, np.uint16), np.zeros(0, np.uint16), (1.0, 2.0),
                           0.5, 30.0, False, 100.0)  # fmt: skip
    assert codec.decode(codec.encode(trace), "trace", robot_id=3).path_xy is None
    snap = m.WorldSnapshot(7, (3,), np.zeros((1, 2)), np.zeros(1))
    assert codec.decode(codec.encode(snap), "snapshot").readings is None


@pytest.mark.parametrize(
    "change",
    [
        {"clusters": np.array([0, 3], "<u2").tobytes()},  # beyond the table's 3 states
        {"inherited": 4},  # more inherited states than the table holds
        {"counts": np.array([1, 2], "<i8").tobytes()},  # 2 counts for 3 centroids
        {"centroids": np.zeros(29, "<f4").tobytes()},
        {"clusters": b"\x00"},  # half a uint16
        {"robot": 4},  # another robot's sms on robot 3's key
    ],
)
def test_a_malformed_sms_trace_is_refused(change):
    d = codec.unpackb(codec.encode(_valid("clusters")))
    d.update(change)
    with pytest.raises(MessageError):
        codec.decode(codec.packb(d), "clusters", robot_id=3)


def test_the_per_tick_arrays_decode_as_writable_native_copies():
    """The agent and the world write into what a sense and an act decode to; every decode is
    its own copy, never a view of the payload or of another decode. A done byte is true when
    it is not zero, whatever its value."""
    for kind in ("sense", "act"):
        payload = codec.encode(_valid(kind))
        first = codec.decode(payload, kind, robot_ids=(3, 4))
        arrays = [v for v in first if isinstance(v, np.ndarray)]
        assert len(arrays) == (3 if kind == "sense" else 4)
        for a in arrays:
            assert a.flags.writeable and a.flags.c_contiguous and a.dtype.isnative
            a[...] = 7
        again = codec.decode(payload, kind, robot_ids=(3, 4))
        assert np.array_equal(again[2], _valid(kind)[2])
    d = codec.unpackb(codec.encode(_valid("act")))
    d["done"] = bytes([2, 0])
    act = codec.decode(codec.packb(d), "act", robot_ids=(3, 4))
    assert act.done.dtype == bool and act.done.tolist() == [True, False]
    assert act.evaluation.dtype == np.int64 and act.step.dtype == np.int64
    for bad, kind in ((b"\x00", "wrong-shape"), ([0, 0], "bad-field")):
        d["done"] = bad
        with pytest.raises(MessageError) as err:
            codec.decode(codec.packb(d), "act", robot_ids=(3, 4))
        assert err.value.kind == kind


def test_huge_finite_numbers_pass_although_their_sum_overflows():
    act = _valid("act")
    cmd = np.full_like(act.commands, 1e308)
    payload = codec.encode(m.Act(act.tick, act.robot_ids, cmd, act.evaluation, act.step, act.done))
    got = codec.decode(payload, "act", robot_ids=(3, 4))
    assert (got.commands == 1e308).all()


def test_positions_may_be_nan_but_never_infinite():
    sense = _valid("sense")
    xy = np.full((2, 2), np.nan)
    ok = m.Sense(
        sense.tick, sense.robot_ids, sense.readings, sense.translation_units, sense.rotation_deg, xy
    )
    assert np.isnan(codec.decode(codec.encode(ok), "sense", robot_ids=(3, 4)).xy).all()
    xy[0, 1] = np.inf
    bad = m.Sense(
        sense.tick, sense.robot_ids, sense.readings, sense.translation_units, sense.rotation_deg, xy
    )
    with pytest.raises(MessageError) as err:
        codec.decode(codec.encode(bad), "sense", robot_ids=(3, 4))
    assert err.value.kind == "non-finite"


def test_robot_ids_must_match_the_key():
    payload = codec.encode(_valid("eval"))
    with pytest.raises(MessageError) as err:
        codec.decode(payload, "eval", robot_id=9)
    assert err.value.kind == "wrong-robot"
    with pytest.raises(MessageError) as err:
        codec.decode(codec.encode(_valid("act")), "act", robot_ids=(3, 5))
    assert err.value.kind == "wrong-robot"


def test_huge_payloads_and_declared_sizes_cannot_exhaust_memory():
    with pytest.raises(MessageError):
        codec.decode(b"\x00" * (codec.MAX_PAYLOAD_BYTES + 1), "act")
    d = codec.unpackb(codec.encode(_valid("sense")))
    d["robots"] = list(range(200_000))  # more robots than a message may carry
    with pytest.raises(MessageError):
        codec.decode(codec.packb(d), "sense")


@FUZZ
@given(key=st.text(max_size=80))
def test_foreign_keys_are_refused(key):
    assume(not key.startswith("swarm/run1/"))
    keys = Keys("run1")
    for parse in (
        lambda k: keys.agent_of(k, "act"),
        lambda k: keys.robot_of(k, "eval"),
        keys.parse_agent_alive,
    ):
        with pytest.raises(MessageError):
            parse(key)


@FUZZ
@given(segment=st.text(max_size=30))
def test_any_robot_segment_gives_a_robot_id_or_a_message_error(segment):
    """The nodes catch MessageError only: nothing else may escape for a key on their
    wildcard subscriptions (``²`` passes str.isdigit and fails int())."""
    keys = Keys("run1")
    for suffix in ("eval", "trace", "sms"):
        try:
            rid = keys.robot_of(f"swarm/run1/robot/{segment}/{suffix}", suffix)
        except MessageError:
            continue
        assert 0 <= rid < MAX_ROBOT_ID and str(rid) == segment.lstrip("0").rjust(1, "0")


@pytest.mark.parametrize("segment", ["²", "99999999999999999999", "1000000", "-1", " 1"])
def test_robot_segments_out_of_range_or_not_ascii_are_foreign(segment):
    with pytest.raises(MessageError):
        Keys("run1").robot_of(f"swarm/run1/robot/{segment}/eval", "eval")


@FUZZ
@given(table=st.dictionaries(st.text(max_size=12), msgpack_values, max_size=6))
def test_config_tables_are_checked_key_by_key(table):
    from experiments.config import ExperimentConfig

    try:
        build(ExperimentConfig, {"evolution": table}, where="fuzz.toml")
    except ConfigError as exc:
        assert "fuzz.toml" in str(exc)


@FUZZ
@given(data=msgpack_values)
def test_arena_files_are_checked(data):
    try:
        parse_arena(
            json.loads(json.dumps(data, default=str)) if not isinstance(data, bytes) else data,
            source="fuzz.json",
        )
    except ArenaError as exc:
        assert "fuzz.json" in str(exc)
    except (TypeError, ValueError) as exc:  # json round trip of exotic values
        assert not isinstance(exc, ArenaError)


@FUZZ
@given(
    walls=st.lists(
        st.lists(st.floats(-500, 500) | st.integers(-500, 500), min_size=4, max_size=4),
        min_size=0,
        max_size=8,
    ),
    sx=st.floats(-100, 400),
    sy=st.floats(-100, 400),
)
def test_random_wall_sets_give_an_arena_or_a_clear_error(walls, sx, sy):
    data = {
        "name": "r",
        "bounds": [0, 0, 300, 300],
        "walls": walls,
        "start": {"x": sx, "y": sy},
        "goal": {"x": 150, "y": 150},
    }
    try:
        arena = parse_arena(data, source="random.json")
    except ArenaError as exc:
        assert "random.json" in str(exc)
    else:
        assert arena.contains(np.array([arena.start_xy]))[0]
