"""The in-process runner's ticks between evaluation ends, in one compiled call (issue 14).

Between two evaluation ends every tick of `run_arena` is the same: the agent clusters the last
tick's sensori-motor vectors and adds displacement's term (`AgentBatch._observe`), its
controllers act (`AgentBatch._brain`), the world loop takes the act (`WorldLoop.take_act`) and
steps the world, whose step is one kernel (`world_server.world._step`), and the visit tracker
records the step (`WorldLoop.step`). In Python that tick made some twenty calls, which took a
third of a paper-protocol worker's time late in its runs (py-spy, 2026-12-18; the kernels took
the rest). `_ticks` calls the same compiled functions (the clusterer's `_assign`,
displacement's `_observe`, the agent's `_tick`, the loop's `_take`, the world's `_step`, the
tracker's `_record`) in the same order, tick after tick, so the numbers are theirs, bit for
bit. Python runs the ticks that leave the common case:

- the act of an evaluation's last step and the tick after it (evaluations end, robots reset
  under protocol ``paper``, reports and result files are written);
- the tick after which a clusterer's table needs more room (`EpsilonMeans._ensure`);
- a tick the world loop does not make every tick (`WorldLoop.common` says which), or one whose
  physics is not ``ready`` (robots came, went or were placed).

It serves batches whose fitnesses need nothing each tick but the batch's clusterer and
displacement's sum, and world loops that stand still without an act (`FusedTicks.eligible`);
any other batch takes the Python path, which computes the same.
"""

from __future__ import annotations

import numpy as np

from robot_agent import agent as _agent
from robot_agent import clustering
from robot_agent.agent import AgentBatch
from robot_agent.fitness import displacement
from swarm_protocol.compiled import kernel
from world_server import loop as _loop
from world_server import trace, world
from world_server.loop import WorldLoop

# how a stretch of ticks ended: at an evaluation's end or the tick limit; with a clusterer
# table full (its arrays to grow); with pymunk's buffer moved (the last tick's cast left to do)
DONE, ROOM, MOVED = 0, 1, 2
# at most this many robot-steps a call (a few seconds), so that Ctrl-C is heard in time
_ROBOT_STEPS_A_CALL = 2**20

# `_ticks`'s clusterer and displacement arguments for a batch without them
_NO_RECORDING = np.zeros((0, 0), dtype=np.uint16)
_EMPTY_F8, _EMPTY_I8, _EMPTY_F4 = np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.float32)
_NO_CLUSTERER = (
    np.zeros((0, 0, 0)), np.zeros((0, 0, 0), np.float32), np.zeros((0, 0), np.int64), _EMPTY_I8,
    _EMPTY_I8, _EMPTY_F8, _EMPTY_F8, 0, _EMPTY_F4, _EMPTY_I8,
)  # fmt: skip
_NO_DISPLACEMENT = (0, 0, _EMPTY_F8, _EMPTY_F8, _EMPTY_I8)
# the compiled callees, which `kernel` puts here when `_ticks` is compiled
assign = observe = brain = take = world_step = record = None


@kernel(
    "UniTuple(i8, 7)(i8,"
    " f8[:, ::1], i8, f8[::1], b1[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1],"
    " i8[::1], i8[::1], i8, i8,"
    " i8, i8, f8[:, :, ::1], f4[:, :, ::1], i8[:, ::1], i8[::1], i8[::1], f8[::1], f8[::1], i8,"
    " f4[::1], i8[::1], b1, u2[:, ::1],"
    " i8, i8, f8[::1], f8[::1], i8[::1],"
    " i8[::1], f8[:, ::1], i8[::1], i8[::1], i8[::1], b1[::1], f8[:, ::1], f8[::1], f8[::1],"
    " f8[::1], b1[::1], f8[::1], f8[:, ::1], f8[::1], b1, f8[:, ::1], f8, b1, f8[:, ::1],"
    " f8[:, ::1], i8[:, ::1], i8[::1], f8[::1], i8[::1], f8[::1], i8[::1], f8[:, ::1], f8[::1],"
    " f8[:, ::1], f8[::1], f8, i8, i8[::1], b1[::1], i8[::1], b1, i8, i8,"
    " f8[:, :, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, :, ::1],"
    " f8[::1], u2[:, ::1], f8[::1], f8[::1], f4[:, :, ::1], i8[::1], f8[:, ::1])",
    calls={
        "assign": clustering._compiled_search, "observe": displacement._observe,
        "brain": _agent._tick, "take": _loop._take, "world_step": world._step,
        "record": trace._record,
    },
)  # fmt: skip
def _ticks(
    max_ticks,
    genomes, hidden, scale, done, a_readings, motors, sms, a_commands, a_step_of, evaluation,
    step, last_step,
    c0, c1, centroids, filt, counts, n, overflow, c_scale, epsilon, max_clusters, acc, joined,
    recording, recorded,
    d0, d1, inv, d_sum, d_ticks,
    slots, commands, step_of, eval_of, open_of, done_of, readings0, trans0, rot0,
    limits, active, heading0, vec, w_trans, stop, xy0, radius, shared, rays, params, index,
    flat, geometry, table, native, order, offsets, velocity, clearance, frame, reach, needed,
    streak, parked, shapes, park, where, settle,
    xy_buf, heading_buf, rot_buf, trans_buf, readings_buf,
    t_geometry, t_steps, best_d2, path, paths, path_n, units,
):  # fmt: skip
    """Up to `max_ticks` common ticks (module docstring), from the agent's `step` (the step of
    its last act), stopping before the act of step `last_step`. The agent's robots are the
    loop's `slots`, every slot in order; clusterer rows `c0:c1` and displacement's `d0:d1` of
    the batch. Tick t reads the world's and the loop's arrays of the tick before (given: ``*0``)
    and writes row ``t % 2`` of the ``*_buf`` arrays. Returns (ticks made, the agent's step,
    robot-steps parked, robots parked in the last tick, how it ended: `DONE`, `ROOM` or
    `MOVED`, the clusterer's largest table, where pymunk's positions are)."""
    cap = centroids.shape[1]
    xy, heading, readings, trans, rot = xy0, heading0, readings0, trans0, rot0
    ticks = parked_steps = parked_now = largest = 0
    while ticks < max_ticks and step + 1 < last_step:
        # the agent: the last tick completed, then this tick's act
        if c1 > c0:
            largest = assign(
                sms[c0:c1], centroids, filt, counts, n, overflow, c_scale, epsilon,
                max_clusters, acc, joined,
            )  # fmt: skip
            if recording:
                for j in range(joined.shape[0]):
                    recorded[step, j] = joined[j]
        if d1 > d0:
            observe(a_readings[d0:d1], trans[d0:d1], rot[d0:d1], inv, d_sum, d_ticks)
        step += 1
        brain(
            genomes, readings, hidden, scale, done, a_readings, motors, sms, a_commands, step,
            a_step_of, units,
        )  # fmt: skip
        # the world loop: the act taken, the world stepped, the step recorded
        take(
            slots, a_commands, evaluation, a_step_of, done, last_step, commands, step_of,
            eval_of, open_of, done_of,
        )  # fmt: skip
        b = ticks % 2
        xy_new, readings_new, trans_new = xy_buf[b], readings_buf[b], trans_buf[b]
        heading_new, rot_new = heading_buf[b], rot_buf[b]
        count, now = world_step(
            commands, limits, active, heading, heading_new, vec, rot_new, w_trans, stop, xy,
            xy_new, trans_new, radius, shared, rays, params, index, flat, geometry,
            readings_new, table, native, order, offsets, velocity, clearance, frame, reach,
            needed, streak, parked, shapes, park, where, settle,
        )  # fmt: skip
        ticks += 1
        parked_steps += count
        parked_now = count
        if now != where:
            return (ticks, step, parked_steps, parked_now, MOVED, largest, now)
        record(xy_new, trans_new, t_geometry, t_steps, best_d2, path, paths, path_n)
        commands[:, :] = 0.0
        xy, heading, readings, trans, rot = xy_new, heading_new, readings_new, trans_new, rot_new
        if c1 > c0 and largest >= cap and cap < max_clusters:  # the table can grow
            return (ticks, step, parked_steps, parked_now, ROOM, largest, where)
    return (ticks, step, parked_steps, parked_now, DONE, largest, where)


class FusedTicks:
    """`run_arena`'s common ticks of `agent` and `loop` (the agent's robots in `slots`)
    through `_ticks`."""

    def __init__(self, agent: AgentBatch, loop: WorldLoop, slots: np.ndarray) -> None:
        self.agent, self.loop, self.slots = agent, loop, np.ascontiguousarray(slots, np.int64)
        observers = agent._observers
        clusters = agent._cluster_rows
        self.eligible = (
            not loop.hold_commands
            and np.array_equal(self.slots, np.arange(loop.world.capacity))
            and len(self.slots) == agent.k
            and (clusters is None or isinstance(clusters, slice))
            and all(
                type(g.fitness) is displacement.DisplacementFitness
                and isinstance(g.index, slice)
                for g in observers
            )
        )  # fmt: skip
        self._kernel = _ticks() if self.eligible else None  # loaded now, not mid-run
        self._cluster_span = (0, 0) if clusters is None else (clusters.start, clusters.stop)
        self._displacement = observers[0] if observers else None
        self._max_ticks = max(1, _ROBOT_STEPS_A_CALL // agent.k)
        self.ticks = 0  # ticks made here so far

    def run(self) -> int:
        """Make the common ticks from here (none if this is not one); returns how many. The
        next sense is then the loop's (`WorldLoop.sense`)."""
        made = 0
        while ticks := self._stretch():  # a stretch ends early to grow a clusterer's table
            made += ticks
        self.ticks += made
        return made

    def _stretch(self) -> int:
        a, loop = self.agent, self.loop
        last_step = a.config.steps - 1
        if (
            self._kernel is None or not a._pending or a.finished or a.step + 1 >= last_step
            or not loop.common(self.slots, a.evaluation)
        ):  # fmt: skip
            return 0
        w = loop.world
        phys, tracker = w.physics, loop.tracker
        c = a.clusters
        n = w.capacity
        xy_buf, readings_buf = np.empty((2, n, 2)), np.empty((2, n, 8))
        heading_buf, rot_buf, trans_buf = np.empty((2, n)), np.empty((2, n)), np.empty((2, n))
        # the world's step from the world's arrays into row 0 of the buffers (`_ticks` swaps)
        args = w.step_args(
            loop.commands, heading_buf[0], rot_buf[0], xy_buf[0], trans_buf[0], readings_buf[0]
        )
        c0, c1 = self._cluster_span
        if c is None:
            cluster = _NO_CLUSTERER
        else:
            cluster = (c.centroids, c._filter, c.counts, c.n, c.overflow, c._scale, c.epsilon,
                       c.max_clusters, c._acc, c.joined)  # fmt: skip
        d = self._displacement
        if d is None:
            disp = _NO_DISPLACEMENT
        else:
            disp = (d.index.start, d.index.stop, d.fitness._inv, d.fitness._sum, d.fitness._ticks)
        (_, limits, active, heading0, _, vec, _, w_trans, stop, xy0, _, _, radius,
         shared, rays, params, index, flat, geometry, _, *physics) = args  # fmt: skip
        ticks, step, parked_steps, parked_now, status, largest, now = self._kernel(
            self._max_ticks,
            a.genomes, a._hidden, a._scale, a.done, a._readings, a._motors, a._sms, a._commands,
            a._step_of, a.evaluation, a.step, last_step,
            c0, c1, *cluster, a._recording, a._joined if a._recording else _NO_RECORDING,
            *disp,
            self.slots, loop.commands, loop.step_of, loop.eval_of, loop.open_of, loop.done_of,
            loop.readings, loop.trans, loop.rot,
            limits, active, heading0, vec, w_trans, stop, xy0, radius, shared, rays, params,
            index, flat, geometry, *physics,
            xy_buf, heading_buf, rot_buf, trans_buf, readings_buf,
            tracker._geometry, tracker._steps, tracker._best_d2, tracker._path, tracker._paths,
            tracker._path_n, a._units,
        )  # fmt: skip
        if not ticks:
            return 0
        a.step = step
        b = (ticks - 1) % 2
        native = phys.stepped(parked_now, now, physics[-3], parked_steps)
        if status == MOVED:  # the last tick's cast, record and commands, left to do
            before = xy0 if ticks == 1 else xy_buf[1 - b]
            w.cast_after(native, before, xy_buf[b], trans_buf[b], readings_buf[b])
            tracker.record(xy_buf[b], trans_buf[b])
            loop.commands[:] = 0.0
        loop.stretched(ticks, xy_buf[b], heading_buf[b], readings_buf[b], trans_buf[b], rot_buf[b])
        if c is not None and largest >= c.centroids.shape[1]:  # ROOM, or MOVED as well
            c._ensure(largest + 1)
        return ticks
