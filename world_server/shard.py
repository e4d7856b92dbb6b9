"""A shard: robots the world server steps together, with what it keeps per world slot.

In a shared arena every robot is in one shard. In an isolated arena an agent of many robots
has a shard of its own, with its own `World` (smaller agents share one): an isolated robot's
trajectory is bit-for-bit the same whichever World it is in and whatever else is in it (see
`physics`), so the lockstep clock can step one agent's robots as soon as that agent's act is
in, while the others are still computing theirs (`node`). No zenoh here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_protocol.messages import Act
from world_server.trace import Trace, VisitTracker
from world_server.world import World


@dataclass(frozen=True)
class Ended:
    """An evaluation that ended with a step: whose, which, at which tick, what was seen."""

    robot_id: int
    evaluation: int
    tick: int
    trace: Trace


class Shard:
    """One World's robots, their last readings and motion, and their agents' last acts.

    ``tick`` is the tick of the next step (the tick of the senses sent for it). ``waiting``
    holds the agents a sense of ``tick`` went to whose act is not in yet.
    """

    def __init__(self, world: World, *, goal_radius_units: float, tick: int = 0) -> None:
        self.world = world
        self.tracker = VisitTracker(world.arena, 0, goal_radius_units=goal_radius_units)
        self.tick = tick
        self.members: dict[str, object] = {}  # agent id -> the node's Member
        self.waiting: set[str] = set()
        self.trans = np.zeros(0)
        self.rot = np.zeros(0)
        self.readings = np.zeros((0, 8))
        self.commands = np.zeros((0, 2))
        self.stepped_xy = np.zeros((0, 2))
        self.step_of = np.zeros(0, np.int64)  # per slot: the step its agent's last act was
        self.eval_of = np.zeros(0, np.int64)
        self.done_of = np.zeros(0, bool)
        # per slot: the first evaluation the world has not ended yet (-1 before the first act)
        self.open_of = np.zeros(0, np.int64)
        # slot -> evaluations whose last act was never stepped; they end at the next step
        # (see `take_act`)
        self.ends_due: dict[int, list[int]] = {}
        self.barrier_of = np.zeros(0, bool)
        self.robot_of = np.zeros(0, np.int64)  # per slot: the robot there, -1 if none

    # -- robots ----------------------------------------------------------------------------
    def add(self, robot_ids: tuple[int, ...]) -> np.ndarray:
        """Place robots at their start poses; returns their slots."""
        index = np.array([self.world.add_robot(start_slot=r) for r in robot_ids], dtype=np.int64)
        self._grow()
        for i in index:
            self.tracker.clear(int(i))
        self.robot_of[index] = robot_ids
        self.step_of[index] = -1
        self.eval_of[index] = 0
        self.done_of[index] = False
        self.open_of[index] = -1
        self.barrier_of[index] = True
        self.trans[index] = 0.0
        self.rot[index] = 0.0
        self.readings[index] = self.world.sense()[index]
        self.stepped_xy[index] = self.world.xy[index]
        return index

    def remove(self, index: np.ndarray) -> None:
        for i in index:
            self.world.remove_robot(int(i))
        self.robot_of[index] = -1
        self.step_of[index] = -1
        for i in index:
            self.ends_due.pop(int(i), None)
        self.barrier_of[index] = False

    def _grow(self) -> None:
        n = self.world.capacity
        extra = n - len(self.trans)
        if extra <= 0:
            return
        self.trans = np.concatenate([self.trans, np.zeros(extra)])
        self.rot = np.concatenate([self.rot, np.zeros(extra)])
        self.readings = np.vstack([self.readings, np.ones((extra, 8))])
        self.stepped_xy = np.vstack([self.stepped_xy, np.zeros((extra, 2))])
        self.commands = np.vstack([self.commands, np.zeros((extra, 2))])
        self.step_of = np.concatenate([self.step_of, np.full(extra, -1)])
        self.eval_of = np.concatenate([self.eval_of, np.zeros(extra, np.int64)])
        self.done_of = np.concatenate([self.done_of, np.zeros(extra, bool)])
        self.open_of = np.concatenate([self.open_of, np.full(extra, -1)])
        self.barrier_of = np.concatenate([self.barrier_of, np.zeros(extra, bool)])
        self.robot_of = np.concatenate([self.robot_of, np.full(extra, -1)])
        self.tracker.resize(n)

    # -- stepping --------------------------------------------------------------------------
    def take_act(self, index: np.ndarray, act: Act) -> None:
        """Keep an agent's act (its robots' slots `index`) for the next step.

        An evaluation's last act may never be stepped: the lockstep clock drops the late act of
        an agent that missed its tick (the agent comes back with the acts of its next
        evaluation), and under the realtime clock an agent that fell behind answers its
        backlog of senses in a burst, so acts replace each other before a step (a burst can
        pass over a whole evaluation). Such an evaluation still ends, at the next step, or its
        trace would never reach the observer.
        """
        new = act.evaluation
        opened = self.open_of[index]
        passed = new > opened
        if passed.any():  # rare (and at a robot's first act, when `opened` is -1)
            for j in np.flatnonzero(passed & (opened >= 0)):
                i = int(index[j])
                self.ends_due.setdefault(i, []).extend(range(int(opened[j]), int(new[j])))
            self.open_of[index] = new
        self.commands[index] = act.commands
        self.step_of[index] = act.step
        self.eval_of[index] = new
        self.done_of[index] = act.done

    def step(self, *, steps: int, reset_ends: bool) -> list[Ended]:
        """Step every robot with its command; returns the evaluations that ended (an act that
        was its evaluation's last step, or one due from `take_act`), whose robots are put back
        at their start pose if `reset_ends`. ``tick`` goes up by one."""
        tick = self.tick
        self.tick += 1
        world = self.world
        if world.capacity == 0 or not world.active.any():
            return []
        res = world.step(self.commands)
        full = world.active.all()  # else removed robots' rows are NaN
        xy, trans, rot = (
            (res.xy, res.translation_units, res.rotation_deg)
            if full
            else (
                np.nan_to_num(res.xy),
                np.nan_to_num(res.translation_units),
                np.nan_to_num(res.rotation_deg),
            )
        )
        self.tracker.record(xy, trans)
        readings = res.readings
        ended = []
        due = self.ends_due
        if due:
            self.ends_due = {}
        for i, evaluations in due.items():
            for e in evaluations:
                trace = self.tracker.finish(i, res.xy[i], res.heading_rad[i])
                ended.append(Ended(int(self.robot_of[i]), e, tick, trace))
        # every robot whose act was its evaluation's last step, in one pass over the slots
        ends = np.flatnonzero((self.step_of == steps - 1) & ~self.done_of & self.barrier_of)
        ended.extend(
            Ended(
                int(self.robot_of[i]),
                int(self.eval_of[i]),
                tick,
                self.tracker.finish(int(i), res.xy[i], res.heading_rad[i]),
            )
            for i in ends
        )
        if len(ends):
            self.step_of[ends] = -1  # handled: a stalled agent's old act must not end it twice
            self.open_of[ends] = self.eval_of[ends] + 1
        if due:
            ends = np.union1d(ends, np.fromiter(due, np.int64, len(due)))
        if len(ends) and reset_ends:
            world.reset(ends)
            readings = world.sense()
        self.readings = readings if full else np.where(np.isnan(readings), 1.0, readings)
        self.trans, self.rot = trans, rot
        self.stepped_xy = xy
        return ended
