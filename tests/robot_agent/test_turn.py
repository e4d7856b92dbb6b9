"""The compiled turn (robot_agent/turn.py) against the Python path it replaces: the same act
bytes every tick, the same reports and tables, and the Python path wherever it must take over.
"""

import numpy as np
import pytest

from robot_agent.agent import AgentBatch, AgentConfig, robot_seed
from robot_agent.turn import CompiledTurn
from swarm_protocol import codec, tickwire
from swarm_protocol.messages import Sense
from world_server.world import World


def _pair(ids, fitness, *, evaluations=4, steps=60, **kw):  # 4 x 60: evaluations 0 and 2 recorded
    cfg = AgentConfig(evaluations=evaluations, steps=steps)

    def make():
        return AgentBatch(
            list(ids), [fitness] * len(ids), [robot_seed(3, r) for r in ids], config=cfg, **kw
        )

    return make(), make()


def _turned(agent):
    ids = agent.robot_ids
    return CompiledTurn(agent, tickwire.SenseReader(ids), tickwire.ActWriter(ids))


def _drive(plain, fast, between=lambda tick: None):
    """`plain` on the Python path drives a World; `fast`'s compiled turn is handed the same
    senses as payloads (`between(tick)` runs before each of its turns). Asserts the
    same act bytes every tick; returns (the reports of each, the turns compiled, the ticks)."""
    turn = _turned(fast)
    assert turn.eligible
    ids = plain.robot_ids
    k, steps = len(ids), plain.config.steps
    world = World("hard")
    world.add_robots(k)
    sense_out, act_out = tickwire.SenseWriter(ids), tickwire.ActWriter(ids)
    sense = Sense(0, plain.robot_ids, world.sense(), np.zeros(k), np.zeros(k), None, 7)
    plain_reports, fast_reports, compiled = [], [], 0
    for tick in range(plain.config.evaluations * steps + 5):
        act, reports = plain.act(sense)
        plain_reports += reports
        expected = bytes(act_out.write(act))
        between(tick)
        got_sense, payload, reports = turn.turn(bytes(sense_out.write(sense)), 7)
        fast_reports += reports
        assert payload is not None and bytes(payload) == expected, tick
        compiled += payload is turn.writer._buf and got_sense is None
        if plain.finished:
            break
        res = world.step(act.commands)
        readings = res.readings
        ends = act.step == steps - 1
        if ends.any():
            world.reset(np.flatnonzero(ends))
            readings = world.sense()
        sense = Sense(tick + 1, ids, readings, res.translation_units, res.rotation_deg, None, 7)
    return plain_reports, fast_reports, compiled, tick + 1


def _same_state(plain, fast):
    assert fast.step == plain.step and fast._pending == plain._pending
    for row in range(plain.k):
        for a, b in zip(plain.clusters.table(row), fast.clusters.table(row), strict=True):
            np.testing.assert_array_equal(a, b)
        assert plain.get_state(row) == fast.get_state(row)


@pytest.mark.parametrize("fitness", ["curiosity", "discovery"])
@pytest.mark.parametrize("ids", [(0,), (4, 5, 6)])
def test_the_compiled_turn_writes_the_python_paths_bytes_every_tick(fitness, ids):
    """Two agents of the same seeds: one on the Python path drives a World, the other is
    handed the same senses as payloads. Their acts are the same bytes every tick, across
    evaluation ends, and so are their reports, their cluster tables at the end and the traces
    of their recorded evaluations."""
    plain, fast = _pair(ids, fitness, record_sms_every=2)
    assert fast._recording
    k = len(ids)
    plain_reports, fast_reports, compiled, ticks = _drive(plain, fast)
    assert fast.finished and len(plain_reports) == k * plain.config.evaluations
    assert fast_reports == plain_reports
    # every turn but those that ended an evaluation (each ends all robots' at once) compiled
    assert compiled == ticks - plain.config.evaluations
    # the clusterer grew its tables on the way (16 centroids a robot at first): the turn
    # bound its new arrays
    assert fast.clusters.centroids.shape[1] > 16
    _same_state(plain, fast)
    # the recorded evaluations' clusters, step by step (their traces)
    assert len(plain.sms_traces) == len(fast.sms_traces) == 2 * k
    for a, b in zip(plain.sms_traces, fast.sms_traces, strict=True):
        assert codec.encode(a) == codec.encode(b)


def test_tables_grown_between_turns_are_the_ones_the_turn_fills():
    """The clusterer's tables replaced between two turns, by another caller (as the Python
    path's `EpsilonMeans.observe` does): the turn binds the new arrays, or the clusters it
    found would go to the old ones and the acts part from the Python path's."""
    plain, fast = _pair((0, 1), "curiosity", evaluations=2)

    def grow(tick):
        if tick in (10, 75):
            fast.clusters._ensure(fast.clusters.centroids.shape[1] + 1)

    plain_reports, fast_reports, _, _ = _drive(plain, fast, grow)
    assert fast_reports == plain_reports and fast.finished
    _same_state(plain, fast)


def test_a_new_binding_is_checked_before_the_kernel_reads_it():
    """The turn calls the kernel without numba's type checks once a binding has passed them:
    an array its owner replaced by one of another type, announced with `unbind`, is checked
    again and refused (the Python path from then on), never read as the old type."""
    _, fast = _pair((0,), "curiosity", evaluations=1)
    turn = _turned(fast)
    world = World("hard")
    world.add_robots(1)
    sense = Sense(0, (0,), world.sense(), np.zeros(1), np.zeros(1), None, 7)
    payload = bytes(tickwire.SenseWriter((0,)).write(sense))
    calls = []
    for _ in range(5):
        calls.append(turn._call)
        sense, out, _ = turn.turn(payload, 7)
        assert sense is None and out is turn.writer._buf
    assert calls[0] is None and calls[1:] == [turn._direct] * 4  # checked once, then direct
    fast.genomes = fast.genomes.astype(np.float32)  # what no code of ours does
    turn.unbind()
    assert turn.turn(payload, 7) == (None, None, [])  # refused at the check
    assert turn._kernel is None  # and the Python path's from now


def test_a_sense_of_another_incarnation_is_read_and_changes_nothing():
    _, fast = _pair((0,), "curiosity")
    turn = _turned(fast)
    world = World("hard")
    world.add_robots(1)
    sense = Sense(3, (0,), world.sense(), np.zeros(1), np.zeros(1), None, 9)
    payload = bytes(tickwire.SenseWriter((0,)).write(sense))
    turn.turn(payload, 9)  # a first turn: the next one would cluster it
    before = (fast.step, fast._pending, fast.get_state(0), fast._commands.copy())
    got, out, reports = turn.turn(payload, 8)
    assert out is None and reports == []
    assert got.tick == 3 and got.incarnation == 9
    np.testing.assert_array_equal(got.readings, sense.readings)
    assert (fast.step, fast._pending, fast.get_state(0)) == before[:3]
    np.testing.assert_array_equal(fast._commands, before[3])


@pytest.mark.parametrize(
    "payload",
    [
        b"\xff garbage",
        b"",
        # valid, but not as the compiled reader reads it: a robot id sent as a float
        codec.packb(
            {
                "k": "sense",
                "v": 1,
                "tick": 0,
                "robots": [0.0],
                "inc": 9,
                "layout": 0,
                "f": bytes(80),
            }
        ),
    ],
)
def test_a_payload_the_reader_declines_is_left_to_the_python_path(payload):
    _, fast = _pair((0,), "curiosity")
    turn = _turned(fast)
    state = fast.get_state(0)
    assert turn.turn(payload, 9) == (None, None, [])
    assert fast.step == 0 and not fast._pending and fast.get_state(0) == state


@pytest.mark.parametrize(
    "fitnesses", [["displacement"], ["novelty"], ["curiosity", "novelty"], ["novelty", "curiosity"]]
)
def test_batches_the_kernel_does_not_serve_are_not_eligible(fitnesses):
    ids = list(range(len(fitnesses)))
    agent = AgentBatch(ids, fitnesses, [robot_seed(0, r) for r in ids])
    turn = _turned(agent)
    assert not turn.eligible
    sense = Sense(0, agent.robot_ids, np.full((len(ids), 8), 0.5), np.zeros(len(ids)),
                  np.zeros(len(ids)), np.zeros((len(ids), 2)), 1)  # fmt: skip
    assert turn.turn(bytes(tickwire.SenseWriter(agent.robot_ids).write(sense)), 1) == (
        None, None, [],
    )  # fmt: skip


def test_the_reader_writer_and_agent_must_host_the_same_robots():
    _, fast = _pair((0, 1), "curiosity")
    with pytest.raises(ValueError, match="same robots"):
        CompiledTurn(fast, tickwire.SenseReader((0,)), tickwire.ActWriter((0, 1)))
