"""The shards as the world server's node drives them (``on_payload``): each agent's acts read
by its `Hosted` reader and taken without numba's checks, its senses written from the loop's
rows (`SenseWriter.write_rows`). Run beside shards that hand out `Sense`s (``on_sense``, the
acts as the test makes them), the payloads and the worlds are the same, byte for byte."""

import numpy as np
import pytest

from swarm_protocol.config import RunConfig
from swarm_protocol.messages import Act
from swarm_protocol.tickwire import ActWriter, SenseWriter
from world_server import shards as shards_module
from world_server.clock import ActIn, Clock, Joined, Left
from world_server.shards import Shards, _wired
from world_server.world import World

STEPS = 5  # evaluations end (and robots are reset or begin where they stopped) every 5 ticks


class Pair:
    """Two clocks and shards fed the same events: ``a`` hands out senses, which the test
    writes with a `SenseWriter` of its own; ``b`` hands out payloads, as the node's do."""

    def __init__(self, *, protocol: str, send_position: bool) -> None:
        self.payloads: dict[str, list[bytes]] = {"a": [], "b": []}
        self.sent: dict[str, int] = {}  # agent -> the tick of its last sense (from a)

        def on_sense(agent, sense):
            self.payloads["a"].append((agent, bytes(SenseWriter(sense.robot_ids).write(sense))))
            self.sent[agent] = sense.tick

        def on_payload(agent, payload):
            self.payloads["b"].append((agent, bytes(payload)))

        self.shards, self.clocks = {}, {}
        for side, kw in (("a", {"on_sense": on_sense}), ("b", {"on_payload": on_payload})):
            self.clocks[side] = Clock(arena_mode="isolated", own_shard_robots=8, now=0.0)
            self.shards[side] = Shards(
                World("hard", mode="isolated"),
                RunConfig(evaluations=100, steps=STEPS, protocol=protocol),
                goal_radius_units=20.0, hold_commands=False, send_position=send_position,
                on_ended=lambda e: None, **kw,
            )  # fmt: skip
        self.acts: dict[str, ActWriter] = {}

    def handle(self, event) -> None:
        for side in "ab":
            self.shards[side].carry_out(self.clocks[side].handle(event, 0.0))

    def act(self, agent: str, commands: np.ndarray, evaluation: int, step: int) -> None:
        robots = self.shards["a"].hosted[agent].robot_ids
        k = len(robots)
        act = Act(
            self.sent[agent], robots, commands, np.full(k, evaluation, np.int64),
            np.full(k, step, np.int64), np.zeros(k, bool),
        )  # fmt: skip
        self.shards["a"].carry_out(self.clocks["a"].handle(ActIn(agent, act), 0.0))
        writer = self.acts.setdefault(agent, ActWriter(robots))
        read = self.shards["b"].hosted[agent].reader.read(bytes(writer.write(act)))
        assert read.commands is self.shards["b"].hosted[agent].reader.own_commands
        self.shards["b"].carry_out(self.clocks["b"].handle(ActIn(agent, read), 0.0))


def _run(pair: Pair, ticks: int = 3 * STEPS + 2) -> None:
    """Agents join a pool, one leaves and a bigger one takes its slots and a new one (its
    slots are not consecutive), and every agent acts for `ticks` ticks, evaluations ending."""
    for event in (Joined("x", (0, 1)), Joined("y", (2,)), Left("x"), Joined("z", (4, 5, 6))):
        pair.handle(event)
    assert list(pair.shards["b"].hosted["z"].slots) == [0, 1, 3]
    rng = np.random.default_rng(11)
    for t in range(ticks):
        for agent in ("y", "z"):
            k = len(pair.shards["a"].hosted[agent].robot_ids)
            pair.act(agent, rng.uniform(-1, 1, (k, 2)), t // STEPS, t % STEPS)


@pytest.mark.parametrize("protocol", ["paper", "embodied"])
@pytest.mark.parametrize("send_position", [False, True])
def test_the_nodes_payloads_are_the_senses_written_and_its_worlds_the_same(
    protocol, send_position, monkeypatch
):
    rows = []
    write_rows = SenseWriter.write_rows

    def counted(self, *args):
        rows.append(args[0])
        return write_rows(self, *args)

    monkeypatch.setattr(SenseWriter, "write_rows", counted)
    pair = Pair(protocol=protocol, send_position=send_position)
    _run(pair)
    a, b = pair.payloads["a"], pair.payloads["b"]
    assert len(a) == len(b) > 30 and a == b
    sides = [next(iter(pair.shards[side].loops.values())) for side in "ab"]
    for name in ("xy", "heading_rad"):
        np.testing.assert_array_equal(getattr(sides[0].world, name), getattr(sides[1].world, name))
    # every sense was written from the rows but those after a step that began evaluations
    # (3 ends), which under protocol embodied carry the start poses: the 2 agents' senses
    starts = 3 * 2 if protocol == "embodied" else 0
    assert len(rows) == len(b) - starts


def test_a_shard_whose_arrays_are_not_the_writers_falls_back_to_the_sense(monkeypatch):
    monkeypatch.setattr(shards_module, "_wired", lambda loop: False)
    monkeypatch.setattr(SenseWriter, "write_rows", None)  # never called
    pair = Pair(protocol="paper", send_position=True)
    _run(pair)
    assert pair.payloads["a"] == pair.payloads["b"]


def test_the_loops_arrays_are_checked_for_type_and_layout():
    pair = Pair(protocol="embodied", send_position=True)
    _run(pair, ticks=STEPS + 1)
    loop = next(iter(pair.shards["b"].loops.values()))
    assert _wired(loop)
    n = len(loop.trans)
    for name, bad in (
        ("readings", np.asfortranarray(loop.readings)),
        ("readings", loop.readings.astype(np.float32)),
        ("readings", loop.readings[:, :7].copy()),
        ("trans", loop.trans[::-1]),
        ("rot", np.zeros(n + 1)),
        ("stepped_xy", loop.stepped_xy.astype(">f8")),
    ):
        good = getattr(loop, name)
        setattr(loop, name, bad)
        assert not _wired(loop), name
        setattr(loop, name, good)
    assert _wired(loop)


@pytest.mark.parametrize("callbacks", [{}, {"on_sense": print, "on_payload": print}])
def test_shards_need_exactly_one_way_to_hand_out_senses(callbacks):
    with pytest.raises(ValueError, match="one of on_sense and on_payload"):
        Shards(
            World("hard", mode="isolated"), RunConfig(), goal_radius_units=20.0,
            hold_commands=False, send_position=False, on_ended=print, **callbacks,
        )  # fmt: skip
