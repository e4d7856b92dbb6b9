"""The world's shards and the agents' robots in them, moved by the clock's commands.

A shard is one `WorldLoop`: the whole arena when it is shared, or in an isolated arena an
agent's robots in their own World (small agents share one). `Shards.carry_out` does what the
`Clock` decided, in order, and hands what must leave the process to the shell's callbacks: a
sense for an agent, an evaluation that ended, a tick every stepping shard has passed. No
zenoh here: the world server's node is the shell, and tests drive it directly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarm_protocol.config import RunConfig
from swarm_protocol.messages import Sense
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
        on_sense: Callable[[str, Sense], None],
        on_ended: Callable[[Ended], None],
        on_ticked: Callable[[int], None] = lambda tick: None,
        on_joined: Callable[[str], None] = lambda agent_id: None,
        on_left: Callable[[str], None] = lambda agent_id: None,
        record_paths: bool = False,
    ) -> None:
        """`world`: the shared arena's World, or in an isolated arena the empty World whose
        settings the shards' Worlds copy."""
        self.world, self.run = world, run
        self.goal_radius_units = goal_radius_units
        self.hold_commands, self.send_position = hold_commands, send_position
        self.on_sense, self.on_ended, self.on_ticked = on_sense, on_ended, on_ticked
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
        self.hosted[c.agent_id] = Hosted(c.robot_ids, c.shard, slots, c.incarnation)
        self.on_joined(c.agent_id)

    def _remove(self, c: Remove) -> None:
        hosted = self.hosted.pop(c.agent_id)
        self.loops[c.shard].remove(hosted.slots)
        if c.last:
            del self.loops[c.shard]
        self.on_left(c.agent_id)

    def _take(self, c: Take) -> None:
        hosted = self.hosted[c.agent_id]
        self.loops[hosted.shard].take_act(hosted.slots, c.act)

    def _step(self, c: Step) -> None:
        loop = self.loops[c.shard]
        loop.tick = c.tick
        for ended in loop.step():
            self.on_ended(ended)

    def _send(self, c: Send) -> None:
        h = self.hosted[c.agent_id]
        sense = self.loops[h.shard].sense(
            h.slots, h.robot_ids, tick=c.tick, incarnation=h.incarnation,
            position=self.send_position, rows=h.rows,
        )  # fmt: skip
        self.on_sense(c.agent_id, sense)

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
