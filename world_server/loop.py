"""The world's side of the experiment: robots stepped with their agents' acts, evaluations
ended, robots reset, visits recorded, traces built. The one place this is done: the
in-process runner drives a `WorldLoop` tick by tick, the world server one per shard from its
clock (`world_server.clock`). No zenoh here.

One step (`step`), in this order:

1. every robot moves with the command of its agent's last act (`take_act`); a robot whose
   agent sent none since the last step stands still (``hold_commands`` False: the lockstep
   clock, the runner) or keeps its command (True: the realtime clock);
2. the visit tracker records every robot's position and the path it achieved;
3. evaluations end, each with its `Trace`: first those an act passed over without their last
   step being stepped (see `take_act`), then every robot whose act was its evaluation's last
   step (step T-1): the rule for an evaluation's end, written only here;
4. robots whose evaluation ended start the next: under protocol ``paper`` back at the start
   pose; under ``embodied`` where they stopped, and their senses carry that pose
   (``start_pose``) for the agent's checkpoint;
5. placements an act asked for (``place``: an agent resuming embodied robots) are applied,
   with a fresh visit record, and the next sense carries the pose as the agent's receipt;
6. the readings of the resulting poses are what the robots sense next (`sense`).

Robots live in slots of the `World` (`add`, `remove`); an isolated robot's trajectory does
not depend on its slot, nor on which other robots share its World (see `physics`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_protocol import PROTOCOL_VERSION
from swarm_protocol.compiled import direct, kernel
from swarm_protocol.messages import Act, Sense
from world_server.trace import Trace, VisitTracker
from world_server.world import World


@dataclass(frozen=True)
class Ended:
    """An evaluation that ended with a step: whose, which, at which tick, what was seen."""

    robot_id: int
    evaluation: int
    tick: int
    trace: Trace


class WorldLoop:
    """One World's robots, their agents' last acts, and what they did since.

    ``tick`` is the tick of the next step (the tick of the senses sent for it).
    """

    def __init__(
        self,
        world: World,
        *,
        steps: int,
        protocol: str,
        goal_radius_units: float,
        hold_commands: bool = False,
        tick: int = 0,
        record_paths: bool = False,
    ) -> None:
        if protocol not in ("paper", "embodied"):
            raise ValueError(f"protocol must be 'paper' or 'embodied', got {protocol!r}")
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        self.world = world
        self.steps = steps
        self.protocol = protocol
        self.hold_commands = hold_commands
        self.tracker = VisitTracker(world.arena, 0, goal_radius_units=goal_radius_units)
        if record_paths:  # every trace carries the robot's path (recordings draw on it)
            self.tracker.record_paths(steps)
        self.tick = tick
        n = 0
        self.readings = np.ones((n, 8))
        self.trans = np.zeros(n)
        self.rot = np.zeros(n)
        self.stepped_xy = np.zeros((n, 2))
        self.commands = np.zeros((n, 2))
        self.robot_of = np.full(n, -1, np.int64)  # per slot: the robot there, -1 if none
        self.step_of = np.zeros(n, np.int64)  # per slot: the step of its agent's last act
        self.eval_of = np.zeros(n, np.int64)
        self.done_of = np.zeros(n, bool)
        self._last_steps = 0  # acts taken since the last step that were an evaluation's last
        # per slot: the first evaluation not ended yet (-1 before the robot's first act)
        self.open_of = np.zeros(n, np.int64)
        # it begins an evaluation from a new pose after the last step: its evaluation ended,
        # or it was placed (the next sense says where, under protocol embodied)
        self.began = np.zeros(n, bool)
        self._began = False  # any of them
        # under protocol embodied, their senses carry the pose they begin from (`sense`)
        self.start_poses = False
        self._full = True  # every slot holds a robot
        self._robots = 0
        self._take = _take()  # compiled (or loaded) now, before the first tick
        self._take_direct = direct(self._take)
        # slot -> evaluations whose last act was never stepped: they end at the next step
        self.ends_due: dict[int, list[int]] = {}
        self.place_due: dict[int, np.ndarray] = {}  # slot -> (x, y, heading) after the step

    # -- robots ------------------------------------------------------------------------------
    def add(self, robot_ids: tuple[int, ...] | list[int]) -> np.ndarray:
        """Put robots at their start poses; returns their slots. In a shared arena a robot's
        slot is its id (robots touch each other: pymunk's order of bodies must not depend on
        the order agents joined or rejoined in); an isolated robot takes any free slot."""
        shared = self.world.mode == "shared"
        slots = np.array(
            [
                self.world.add_robot(start_slot=int(r), index=int(r) if shared else None)
                for r in robot_ids
            ],
            dtype=np.int64,
        )
        self._grow()
        for i in slots:
            self.tracker.clear(int(i))
        self.robot_of[slots] = robot_ids
        self.step_of[slots] = -1
        self.eval_of[slots] = 0
        self.done_of[slots] = False
        self.open_of[slots] = -1
        self.began[slots] = False
        self.commands[slots] = 0.0
        self.trans[slots] = 0.0
        self.rot[slots] = 0.0
        readings = self.world.sense()
        if self.world.mode == "shared":  # the others see the newcomers (and they, the others)
            active = self.world.active
            self.readings[active] = readings[active]
        else:
            self.readings[slots] = readings[slots]
        self.stepped_xy[slots] = self.world.xy[slots]
        self._full = bool(self.world.active.all())
        self._robots += len(slots)
        return slots

    def remove(self, slots: np.ndarray) -> None:
        for i in slots:
            self.world.remove_robot(int(i))
            self.ends_due.pop(int(i), None)
            self.place_due.pop(int(i), None)
        self.robot_of[slots] = -1
        self.step_of[slots] = -1
        self.commands[slots] = 0.0
        self._full = bool(self.world.active.all())
        self._robots -= len(slots)

    def place(self, slots: np.ndarray, poses: np.ndarray) -> None:
        """Put robots at poses (k, 3) = x, y, heading in radians, at rest, with a fresh visit
        record: a resumed robot continues exactly where its checkpoint says it stood."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        slots = np.asarray(slots, dtype=np.int64)
        self.world.place(slots, poses[:, :2], poses[:, 2])
        for i in slots:
            self.tracker.clear(int(i))
        self.readings[slots] = self.world.sense()[slots]
        self.stepped_xy[slots] = poses[:, :2]
        self.trans[slots] = 0.0
        self.rot[slots] = 0.0

    @property
    def empty(self) -> bool:
        return self._robots == 0

    def _grow(self) -> None:
        extra = self.world.capacity - len(self.trans)
        if extra <= 0:
            return

        def more(a: np.ndarray, fill: object) -> np.ndarray:
            return np.concatenate([a, np.full((extra, *a.shape[1:]), fill, dtype=a.dtype)])

        self.readings = more(self.readings, 1.0)
        self.trans, self.rot = more(self.trans, 0.0), more(self.rot, 0.0)
        self.stepped_xy, self.commands = more(self.stepped_xy, 0.0), more(self.commands, 0.0)
        self.robot_of, self.step_of = more(self.robot_of, -1), more(self.step_of, -1)
        self.eval_of, self.open_of = more(self.eval_of, 0), more(self.open_of, -1)
        self.done_of = more(self.done_of, False)
        self.began = more(self.began, False)
        self.tracker.resize(self.world.capacity)

    # -- one exchange ------------------------------------------------------------------------
    def take_act(self, slots: np.ndarray, act: Act, *, unchecked: bool = False) -> None:
        """Keep an agent's act (its robots' `slots`) for the next step.

        An evaluation's last act may never be stepped: the lockstep clock drops the late act of
        an agent that missed its tick (the agent comes back with the acts of its next
        evaluation), and under the realtime clock an agent that fell behind answers its
        backlog of senses in a burst, so acts replace each other before a step (a burst can
        pass over a whole evaluation). Such an evaluation still ends, at the next step, or its
        trace would never reach the observer.

        `unchecked`: the kernel is called without numba's dispatch (`compiled.direct`), which
        checks the types and layouts of its arguments (0.5 us of an act's 1 us). The caller
        vouches for them: int64 `slots` and the act's arrays, C-contiguous, of the act's
        message types (as an `ActReader`'s own are). The loop's own arrays always are: they
        are made only by ``__init__`` and `_grow`, and changed in place.
        """
        # an act's arrays are C-contiguous (the agent's, or the codec's): checked, numba's
        # dispatcher refuses any other
        last = (self._take_direct if unchecked else self._take)(
            slots, act.commands, act.evaluation, act.step, act.done, self.steps - 1,
            self.commands, self.step_of, self.eval_of, self.open_of, self.done_of,
        )  # fmt: skip
        if last < 0:  # rare: the act passes over evaluations never ended
            new, opened = act.evaluation, self.open_of[slots]
            for j in np.flatnonzero((new > opened) & (opened >= 0)):
                i = int(slots[j])
                self.ends_due.setdefault(i, []).extend(range(int(opened[j]), int(new[j])))
            self.open_of[slots] = new
            last = self._take(
                slots, act.commands, act.evaluation, act.step, act.done, self.steps - 1,
                self.commands, self.step_of, self.eval_of, self.open_of, self.done_of,
            )  # fmt: skip
        self._last_steps += last
        if act.place is not None:
            for j in np.flatnonzero(np.isfinite(act.place).all(axis=1)):
                self.place_due[int(slots[j])] = act.place[j].copy()

    def step(self) -> list[Ended]:
        """One step of every robot (the module docstring gives the order); returns the
        evaluations that ended. ``tick`` goes up by one."""
        tick = self.tick
        self.tick += 1
        world = self.world
        if not self._robots:
            self._last_steps = 0
            return []
        if self._began:
            self.began[:] = False
            self._began = False
        res = world.step(self.commands)
        full = self._full  # else removed robots' rows are NaN
        if full:
            xy, trans, rot = res.xy, res.translation_units, res.rotation_deg
        else:
            xy = np.nan_to_num(res.xy)
            trans = np.nan_to_num(res.translation_units)
            rot = np.nan_to_num(res.rotation_deg)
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
        last = _NONE
        if self._last_steps:  # some act since the last step was its evaluation's last
            self._last_steps = 0
            last = np.flatnonzero((self.step_of == self.steps - 1) & ~self.done_of)
            for i in last:
                trace = self.tracker.finish(int(i), res.xy[i], res.heading_rad[i])
                ended.append(Ended(int(self.robot_of[i]), int(self.eval_of[i]), tick, trace))
            self.step_of[last] = -1  # ended: a command held for the next step ends nothing
        moved = False
        if ended:
            self.open_of[last] = self.eval_of[last] + 1
            ends = np.union1d(last, np.fromiter(due, np.int64, len(due))) if due else last
            self.began[ends] = True
            self._began = True
            if self.protocol == "paper":
                world.reset(ends)
                moved = True
        if self.place_due:
            placing, self.place_due = self.place_due, {}
            slots = np.fromiter(placing, np.int64, len(placing))
            poses = np.array(list(placing.values()))
            world.place(slots, poses[:, :2], poses[:, 2])
            for i in slots:
                self.tracker.clear(int(i))
            self.began[slots] = True  # the agent's confirmation that it is there
            self._began = True
            trans, rot = trans.copy(), rot.copy()
            trans[slots] = 0.0
            rot[slots] = 0.0
            xy = xy.copy()
            xy[slots] = poses[:, :2]
            moved = True
        if moved:
            readings = world.sense()
        self.readings = readings if full else np.where(np.isnan(readings), 1.0, readings)
        self.trans, self.rot = trans, rot
        self.stepped_xy = xy
        self.start_poses = self._began and self.protocol == "embodied"
        if not self.hold_commands:
            self.commands[:] = 0.0
        return ended

    def common(self, slots: np.ndarray, evaluation: np.ndarray) -> bool:
        """Whether the next steps of the robots in `slots`, whose agent acts evaluations
        `evaluation`, are common ones until an act of an evaluation's last step: no evaluation
        or placement due, none just begun, every slot holding a robot, physics ``ready``. A
        common step is `take_act` and `step` with nothing to end, reset or place: what a
        compiled stretch of ticks makes (`experiments.fused`, then `stretched`)."""
        if self.ends_due or self.place_due or self._began or not self._full or self._last_steps:
            return False
        opened = self.open_of[slots]
        if np.any((evaluation > opened) & (opened >= 0)):  # `take_act` ends evaluations
            return False
        return self.world.physics.ready

    def stretched(
        self, ticks: int, xy: np.ndarray, heading: np.ndarray, readings: np.ndarray,
        translation: np.ndarray, rotation: np.ndarray,
    ) -> None:  # fmt: skip
        """After `ticks` common steps made by a compiled stretch (`common`): the arrays of
        the last one, as `step` keeps them."""
        self.tick += ticks
        self.world.xy, self.world.heading_rad = xy, heading
        self.readings, self.trans, self.rot, self.stepped_xy = readings, translation, rotation, xy

    def sense(
        self,
        slots: np.ndarray,
        robot_ids: tuple[int, ...],
        *,
        tick: int,
        incarnation: int = 0,
        position: bool = False,
        rows: slice | None = None,
    ) -> Sense:
        """What the robots in `slots` sense for the step of `tick`: the readings and motion of
        the last step, the position where `position` (novelty's privilege), and under
        protocol embodied the start pose of an evaluation that just began.

        `rows`: the same slots as a slice, where they are consecutive (`Shards` keeps one for
        each agent). The sense's arrays are then views of the loop's, as they are for a batch
        of every slot: valid until the loop's next step or placement, so a caller that keeps
        the sense copies them. A slice costs a 2-D array 0.2 us, a gather of one row 1.6."""
        if len(slots) == len(self.readings):  # every slot, in order (the runner's batch)
            readings, trans, rot, xy = self.readings, self.trans, self.rot, self.stepped_xy
        else:
            at = slots if rows is None else rows
            readings, trans, rot = self.readings[at], self.trans[at], self.rot[at]
            xy = self.stepped_xy[at] if position else None
        start = None
        if self.start_poses:
            began = self.began[slots]
            if began.any():
                start = np.full((len(slots), 3), np.nan)
                begun = slots[began]
                start[began, :2] = self.world.xy[begun]
                start[began, 2] = self.world.heading_rad[begun]
        # the named tuple built without its Python-level __new__ (a frame less, every tick)
        return _new_tuple(Sense, (
            tick, robot_ids, readings, trans, rot, xy if position else None, incarnation, start,
            PROTOCOL_VERSION,
        ))  # fmt: skip


_NONE = np.zeros(0, np.int64)
_new_tuple = tuple.__new__


@kernel("i8(i8[::1], f8[:, ::1], i8[::1], i8[::1], b1[::1], i8, f8[:, ::1], i8[::1], i8[::1],"
        " i8[::1], b1[::1])")  # fmt: skip
def _take(slots, commands_in, evaluation, step, done, last_step, commands, step_of, eval_of,
          open_of, done_of):  # fmt: skip
    """Keep an act for the robots of `slots`; returns how many of them act their evaluation's
    last step, or -1 (changing nothing) if it passes over an evaluation not ended yet."""
    for j in range(slots.shape[0]):
        opened = open_of[slots[j]]
        if evaluation[j] > opened >= 0:
            return -1
    last = 0
    for j in range(slots.shape[0]):
        i = slots[j]
        if open_of[i] < 0:  # its first act
            open_of[i] = evaluation[j]
        commands[i, 0] = commands_in[j, 0]
        commands[i, 1] = commands_in[j, 1]
        step_of[i] = step[j]
        eval_of[i] = evaluation[j]
        done_of[i] = done[j]
        if step[j] == last_step and not done[j]:
            last += 1
    return last
