"""The world's shards and the agents' robots in them, moved by the clock's commands.

A shard is one `WorldLoop`: the whole arena when it is shared, or in an isolated arena an
agent's robots in their own World (small agents share one). `Shards.carry_out` does what the
`Clock` decided, in order, and hands what must leave the process to the shell's callbacks: a
sense for an agent (or, with ``on_payload``, its payload), an evaluation that ended, a tick
every stepping shard has passed. No zenoh here: the world server's node is the shell, and
tests drive it directly.

With ``on_payload``, each hosted agent has an `ActReader`, for the shell to read its acts
with (an act it read is taken without numba's type checks), and a `SenseWriter`: a sense
without a start pose is written from the rows of its slots in the loop's arrays, in one
compiled call (`SenseWriter.write_rows`), without a `Sense` made. A pool's step is followed
by one such call per agent, which a one-robot agent's tick pays in the world's thread. That
call is not dispatched by numba either, so it relies on the loop's arrays being of its types
and layouts: `Shards` checks them whenever a step or a placement may have replaced them, and
falls back to `WorldLoop.sense` and `SenseWriter.write` for a shard whose arrays are not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarm_protocol.config import RunConfig
from swarm_protocol.messages import Sense
from swarm_protocol.tickwire import ActReader, SenseWriter
from world_server.clock import SHARED, Place, Remove, Send, Step, Take, Ticked
from world_server.loop import Ended, WorldLoop
from world_server.world import World


@dataclass
class Hosted:
    """An agent's robots in the world: their shard, slots and incarnation."""

    robot_ids: tuple[int, ...]
    shard: int
    slots: np.ndarray
    incarnation: int
    # with ``on_payload``: its acts' reader (the shell's) and its senses' writer (`Shards`')
    reader: ActReader | None = None
    writer: SenseWriter | None = None
    rows: slice | None = field(default=None, init=False)  # the slots as a slice, if consecutive

    def __post_init__(self) -> None:
        s = self.slots
        if len(s) and (np.diff(s) == 1).all():
            self.rows = slice(int(s[0]), int(s[-1]) + 1)


class Shards:
    def __init__(
        self,
        world: World,
        run: RunConfig,
        *,
        goal_radius_units: float,
        hold_commands: bool,
        send_position: bool,
        on_sense: Callable[[str, Sense], None] | None = None,
        on_ended: Callable[[Ended], None],
        on_ticked: Callable[[int], None] = lambda tick: None,
        on_joined: Callable[[str], None] = lambda agent_id: None,
        on_left: Callable[[str], None] = lambda agent_id: None,
        on_payload: Callable[[str, bytes | bytearray], None] | None = None,
        record_paths: bool = False,
    ) -> None:
        """`world`: the shared arena's World, or in an isolated arena the empty World whose
        settings the shards' Worlds copy. Each sense goes to `on_sense`, or written (tickwire)
        to `on_payload`: give one of them."""
        if (on_sense is None) == (on_payload is None):
            raise ValueError("give one of on_sense and on_payload")
        self.world, self.run = world, run
        self.goal_radius_units = goal_radius_units
        self.hold_commands, self.send_position = hold_commands, send_position
        self.on_sense, self.on_ended, self.on_ticked = on_sense, on_ended, on_ticked
        self.on_payload = on_payload
        # per shard: its loop's arrays are what `SenseWriter.write_rows` reads unchecked
        self._wired: dict[int, bool] = {}
        self.on_joined, self.on_left = on_joined, on_left
        self.record_paths = record_paths
        self.loops: dict[int, WorldLoop] = {}
        if world.mode == "shared":
            self.loops[SHARED] = self._loop(world)
        self.hosted: dict[str, Hosted] = {}
        self._do = {
            Place: self._place,
            Remove: self._remove,
            Take: self._take,
            Step: self._step,
            Send: self._send,
            Ticked: lambda c: self.on_ticked(c.tick),
        }

    def _loop(self, world: World) -> WorldLoop:
        return WorldLoop(
            world,
            steps=self.run.steps,
            protocol=self.run.protocol,
            goal_radius_units=self.goal_radius_units,
            hold_commands=self.hold_commands,
            record_paths=self.record_paths,
        )

    def carry_out(self, commands: list) -> None:
        do = self._do
        for command in commands:
            do[type(command)](command)

    def _place(self, c: Place) -> None:
        loop = self.loops.get(c.shard)
        if loop is None:  # an isolated arena's new shard: a World of its own
            loop = self.loops[c.shard] = self._loop(self.world.sibling())
        slots = loop.add(c.robot_ids)
        h = self.hosted[c.agent_id] = Hosted(c.robot_ids, c.shard, slots, c.incarnation)
        if self.on_payload is not None:
            h.reader, h.writer = ActReader(c.robot_ids), SenseWriter(c.robot_ids)
        self._wired[c.shard] = _wired(loop)
        self.on_joined(c.agent_id)

    def _remove(self, c: Remove) -> None:
        hosted = self.hosted.pop(c.agent_id)
        self.loops[c.shard].remove(hosted.slots)
        if c.last:
            del self.loops[c.shard]
            del self._wired[c.shard]
        self.on_left(c.agent_id)

    def _take(self, c: Take) -> None:
        h = self.hosted[c.agent_id]
        # an act its reader read (the shell's every act but an odd one): its arrays are known
        unchecked = h.reader is not None and c.act.commands is h.reader.own_commands
        self.loops[h.shard].take_act(h.slots, c.act, unchecked=unchecked)

    def _step(self, c: Step) -> None:
        loop = self.loops[c.shard]
        loop.tick = c.tick
        for ended in loop.step():
            self.on_ended(ended)
        self._wired[c.shard] = _wired(loop)

    def _send(self, c: Send) -> None:
        h = self.hosted[c.agent_id]
        loop = self.loops[h.shard]
        if h.writer is not None and self._wired[h.shard] and not loop.start_poses:
            payload = h.writer.write_rows(
                c.tick, h.incarnation, h.slots, loop.readings, loop.trans, loop.rot,
                loop.stepped_xy if self.send_position else None,
            )  # fmt: skip
            if payload is not None:
                self.on_payload(c.agent_id, payload)
                return
        sense = loop.sense(
            h.slots, h.robot_ids, tick=c.tick, incarnation=h.incarnation,
            position=self.send_position, rows=h.rows,
        )  # fmt: skip
        if h.writer is None:
            self.on_sense(c.agent_id, sense)
        else:
            self.on_payload(c.agent_id, h.writer.write(sense))

    def poses(self) -> tuple[tuple[int, ...], np.ndarray, np.ndarray, np.ndarray]:
        """Every robot's id, position, heading and the readings it senses next (N, 8), in
        robot-id order."""
        ids, xy, heading, readings = [], [], [], []
        for h in self.hosted.values():
            loop = self.loops[h.shard]
            ids.extend(h.robot_ids)
            xy.append(loop.world.xy[h.slots])
            heading.append(loop.world.heading_rad[h.slots])
            readings.append(loop.readings[h.slots])
        if not ids:
            return (), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 8))
        order = np.argsort(ids, kind="stable")
        return (
            tuple(int(ids[i]) for i in order),
            np.concatenate(xy)[order],
            np.concatenate(heading)[order],
            np.concatenate(readings)[order],
        )


_F8 = np.dtype(np.float64)  # native: numpy's native float64 dtype is this one object


def _wired(loop: WorldLoop) -> bool:
    """Whether the loop's sensed arrays are of the types and layouts `SenseWriter.write_rows`
    reads them as: native float64, C-contiguous and aligned (numpy's ``carray``; writable
    too), one row per slot, readings (N, 8) and positions (N, 2)."""
    r, t, q, x = loop.readings, loop.trans, loop.rot, loop.stepped_xy
    n = len(t)
    return (
        r.dtype is _F8 and t.dtype is _F8 and q.dtype is _F8 and x.dtype is _F8
        and r.shape == (n, 8) and q.shape == (n,) and x.shape == (n, 2) and t.ndim == 1
        and r.flags.carray and t.flags.carray and q.flags.carray and x.flags.carray
    )  # fmt: skip
