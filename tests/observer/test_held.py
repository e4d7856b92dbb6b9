"""A world trace waiting for its agent's report when the observer stops is kept in the run
directory and taken back by the resumed observer: stopped together (Ctrl-C), the world loses
the traces it keeps for the observer, while the agent's checkpoint keeps its report."""

import numpy as np

from observer.metrics import MetricsConfig
from observer.node import HELD_TRACES, ObserverNode
from swarm_protocol import codec
from swarm_protocol.keys import Keys
from swarm_protocol.messages import EvalReport, TraceMessage

KEYS = Keys("held")


def _node(session, out):
    return ObserverNode(
        session, KEYS, out, "hard", "curiosity", MetricsConfig(), robots=2, evaluations=2
    )


def _report(rid, evaluation):
    return EvalReport(rid, evaluation, 99, 1.0, 0.5, 0.1, "first", False, 0, 3)


def _trace(rid, evaluation):
    cells = np.array([1, 2], dtype=np.uint16)
    return TraceMessage(rid, evaluation, 99, cells, cells, (50.0, 50.0), 0.0, 10.0, False, 9.0)


def test_a_trace_held_at_the_stop_meets_its_report_after_the_rerun(router_session, tmp_path):
    first = _node(router_session, tmp_path)
    first._write(first.pairs.report(_report(0, 0)))
    first._write(first.pairs.trace(0, 0, _trace(0, 0)))  # a whole row
    # the trace of robot 1's evaluation 0 is in the queue, not yet handled, at the stop
    first.events.put(("trace", KEYS.trace(1), codec.encode(_trace(1, 0))))
    first.close()
    assert (tmp_path / HELD_TRACES).exists()
    again = _node(router_session, tmp_path)
    assert (1, 0) not in again.written
    again._write(again.pairs.report(_report(1, 0)))  # the agent gives its report again
    assert {(0, 0), (1, 0)} <= again.written
    again.close()
    assert not (tmp_path / HELD_TRACES).exists()  # nothing waits any more
    third = _node(router_session, tmp_path)
    assert third.pairs.held_traces() == [] and len(third.written) == 2
    third.close()


def test_a_held_trace_whose_row_is_written_is_not_taken_back(router_session, tmp_path):
    node = _node(router_session, tmp_path)
    node._write(node.pairs.report(_report(0, 0)))
    node._write(node.pairs.trace(0, 0, _trace(0, 0)))
    node.close()
    (tmp_path / HELD_TRACES).write_bytes(codec.packb([[0, codec.encode(_trace(0, 0))]]))
    again = _node(router_session, tmp_path)
    assert again.pairs.held_traces() == []
    again.close()


def test_a_garbled_file_of_held_traces_is_a_counted_drop_not_a_crash(router_session, tmp_path):
    for garbage in (b"\x00\x01garbage", codec.packb({"a": 1}), codec.packb([[0, b"xx"]])):
        (tmp_path / HELD_TRACES).write_bytes(garbage)
        node = _node(router_session, tmp_path)
        assert node.drops.counts == {"bad-held-traces": 1}
        assert node.pairs.held_traces() == []
        node.close()
