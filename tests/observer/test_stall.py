"""The observer warns when no evaluation row arrives for --stall-warn seconds, naming the
robots it waits for and what each last reported."""

import logging

import numpy as np

from observer.metrics import MetricsConfig
from observer.node import ObserverNode
from swarm_protocol.keys import Keys
from swarm_protocol.messages import EvalReport, TraceMessage


def _report(rid: int, evaluation: int) -> EvalReport:
    return EvalReport(rid, evaluation, 99, 1.0, 0.5, 0.1, "first", False, 0, 3)


def _trace(rid: int, evaluation: int) -> TraceMessage:
    cells = np.array([1, 2], dtype=np.uint16)
    return TraceMessage(rid, evaluation, 99, cells, cells, (50.0, 50.0), 0.0, 10.0, False, 9.0)


def test_a_quiet_observer_names_the_robots_it_waits_for(router_session, tmp_path, caplog):
    node = ObserverNode(
        router_session, Keys("stall"), tmp_path, "hard", "curiosity", MetricsConfig(),
        robots=3, evaluations=2, stall_warn_s=5.0,
    )  # fmt: skip
    try:
        node._write(node.pairs.report(_report(0, 0)))
        node._write(node.pairs.trace(0, 0, _trace(0, 0)))
        node._write(node.pairs.report(_report(0, 1)))
        node._write(node.pairs.trace(0, 1, _trace(0, 1)))  # robot 0 is done
        node._write(node.pairs.report(_report(1, 0)))
        node._write(node.pairs.trace(1, 0, _trace(1, 0)))
        node.pairs.report(_report(1, 1))  # its world trace never comes
        start = node._last_row_at
        with caplog.at_level(logging.WARNING, logger="observer.node"):
            node._warn_if_stalled(start + 4.0)  # not yet quiet for 5 s
            assert not caplog.records
            node._warn_if_stalled(start + 6.0)
            node._warn_if_stalled(start + 7.0)  # once per quiet period, not every second
        [warning] = [r.getMessage() for r in caplog.records]
        assert "no evaluation row for 6 s (3 of 6 written): waiting for 2 robots" in warning
        assert "robot 0" not in warning
        assert (
            "robot 1: evaluations 0-0 written (the agent's report of evaluation 1 has no "
            "world trace)" in warning
        )
        assert "robot 2: nothing yet" in warning
    finally:
        node.close()
