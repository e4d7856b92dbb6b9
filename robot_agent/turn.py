"""A swarm agent's common turn in one compiled call: the sense read, the last tick clustered,
the brain's tick and the act written (issue 14).

In a swarm each agent process finds its caches flushed by the others, and a call costs about
what its *number* of calls costs (docs/results/benchmarks.md, "a swarm agent's turn with cold
caches"). The turn of `AgentNode.serve` made three compiled calls (`SenseReader.read`,
`AgentBatch.act`, `ActWriter.write`) and some twenty Python ones around them. `_turn` calls
the same four compiled functions (`tickwire._read`, the clusterer's `_assign`, the agent's
`_tick`, `tickwire._write_act`) from one kernel, so the numbers are theirs, bit for bit; Python
runs only where the turn leaves the common case:

- a payload the reader declines (the codec's path reads it, or refuses it);
- a sense of another incarnation (the node's placement logic decides);
- an evaluation's last step (its end is Python's: reports, the ES, the fitness).

It serves batches whose every robot clusters online (curiosity, discovery) and whose fitnesses
watch no tick (`CompiledTurn.eligible`); any other batch takes the Python path, which computes
the same thing.
"""

from __future__ import annotations

import logging

import numpy as np

from robot_agent import agent as _agent
from robot_agent import clustering
from robot_agent.agent import AgentBatch
from swarm_protocol import tickwire
from swarm_protocol.compiled import direct, kernel
from swarm_protocol.messages import EvalReport, Sense
from swarm_protocol.tickwire import ActWriter, SenseReader

log = logging.getLogger(__name__)

# what `_turn` did: nothing but decline; read a sense only; read it and cluster the last tick,
# which was an evaluation's last; all but write the act; everything
DECLINED, READ, ENDED, ACTED, WRITTEN = 0, 1, 2, 3, 4

_NOTHING_RECORDED = np.zeros((0, 0), dtype=np.uint16)
# the compiled callees, which `kernel` puts here when `_turn` is compiled
read = assign = brain = write = None


@kernel(
    "UniTuple(i8, 6)(Bytes(uint8, 1, 'C', readonly=True), i8, b1, i8, b1, i8[::1], i8[:, ::1],"
    " f8[::1], i8[::1], b1[::1], i8, f8[:, :, ::1], f4[:, :, ::1], i8[:, ::1], i8[::1],"
    " i8[::1], f8[::1], f8[::1], i8, f4[::1], i8[::1], f8[:, ::1], i8, f8[::1], b1[::1],"
    " f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], i8[::1], u1[::1], i8[::1], i8[::1],"
    " u2[:, ::1], f8[:, ::1])",
    calls={
        "read": tickwire._read, "assign": clustering._compiled_search, "brain": _agent._tick,
        "write": tickwire._write_act,
    },
)  # fmt: skip
def _turn(
    buf, incarnation, pending, step, recording,
    ids, fields, floats, ints, flags, steps,
    centroids, filt, counts, n, overflow, cluster_scale, epsilon, max_clusters, acc, joined,
    genomes, hidden, scale, done, readings_out, motors, sms, commands, step_of,
    out, at, evaluation, recorded, units,
):  # fmt: skip
    """One turn (module docstring): returns (what it did, tick, incarnation, layout, the
    clusterer's largest table, the step). The sense's payload and the four values a turn
    may change come first; the arrays after them stay the same objects from turn to turn
    (`CompiledTurn` binds them once)."""
    ok, tick, inc, layout = read(buf, 0, ids, fields, floats, ints, flags)
    if not ok:
        return (DECLINED, 0, 0, 0, 0, step)
    if inc != incarnation:
        return (READ, tick, inc, layout, 0, step)
    largest = 0
    if pending:  # the last tick, completed by this sense
        largest = assign(
            sms, centroids, filt, counts, n, overflow, cluster_scale, epsilon, max_clusters, acc,
            joined,
        )  # fmt: skip
        if recording:  # the clusters the steps of a recorded evaluation joined
            for j in range(joined.shape[0]):
                recorded[step, j] = joined[j]
        step += 1
        if step == steps:
            return (ENDED, tick, inc, layout, largest, step)
    k = ids.shape[0]
    brain(
        genomes, floats[: 8 * k].reshape((k, 8)), hidden, scale, done, readings_out, motors,
        sms, commands, step, step_of, units,
    )  # fmt: skip
    if not write(out, at, tick, commands, evaluation, step_of, done):
        return (ACTED, tick, inc, layout, largest, step)
    return (WRITTEN, tick, inc, layout, largest, step)


class CompiledTurn:
    """`agent`'s turns through `_turn`, reading with `reader` and writing with `writer` (for
    the agent's robots).

    The kernel's arrays are bound once, in a tuple, and a turn passes only the payload and
    the four values that change from turn to turn: in a swarm, where every attribute a turn
    reads is a cache miss, 35 arguments fetched and type-checked on every call cost more than
    the kernel. The first call on a new binding goes through numba's dispatcher, which
    checks every argument's type and layout; the calls after it pass the same objects to
    the kernel's machine code (`compiled.direct`). The binding is made anew:
    - when the clusterer's tables were replaced (`EpsilonMeans._ensure` grows them; no other
      bound array is ever replaced after construction), whoever grew them;
    - after any turn that left the common case, since Python then ran;
    - after `unbind`, which the node calls before its own Python path."""

    def __init__(self, agent: AgentBatch, reader: SenseReader, writer: ActWriter) -> None:
        if not reader.robot_ids == writer.robot_ids == agent.robot_ids:
            raise ValueError("the reader, the writer and the agent must have the same robots")
        self.agent, self.reader, self.writer = agent, reader, writer
        self.eligible = (
            tickwire._NATIVE and agent.clusters is not None and not agent._observers
            and agent._cluster_rows == slice(0, agent.k)
        )  # fmt: skip
        self._kernel = _turn() if self.eligible else None  # loaded now, not mid-run
        self._direct = None if self._kernel is None else direct(self._kernel)
        self._args: tuple = ()  # the bound arrays (`_bind`)
        self._call = None  # how the next turn calls the kernel; None: bind anew first
        self._centroids = None  # the clusterer's centroids when bound

    def unbind(self) -> None:
        """Bind the kernel's arrays anew at the next turn (their owner may have replaced
        one)."""
        self._call = None

    def _bind(self) -> None:
        a = self.agent
        r, w, c = self.reader, self.writer, a.clusters
        recorded = getattr(a, "_joined", None)
        self._args = (
            r._ids, r._fields, r._floats, r._ints, r._done, a.config.steps,
            c.centroids, c._filter, c.counts, c.n, c.overflow, c._scale, c.epsilon,
            c.max_clusters, c._acc, c.joined, a.genomes, a._hidden, a._scale, a.done,
            a._readings, a._motors, a._sms, a._commands, a._step_of, w._out, w._at,
            a.evaluation, _NOTHING_RECORDED if recorded is None else recorded, a._units,
        )  # fmt: skip
        self._centroids = c.centroids
        self._call = self._kernel  # checked by the dispatcher once, then direct

    def turn(
        self, payload: bytes, incarnation: int
    ) -> tuple[Sense | None, bytes | bytearray | None, list[EvalReport]]:
        """The turn for the sense in `payload`, if it is of `incarnation`: (the sense if one
        was read and the caller may need it, the act's payload, the reports of evaluations
        that ended). Without a payload the caller takes its Python path: from the sense given
        (of another incarnation), or from `payload` itself (declined, or an ineligible turn).
        A turn that returns no sense and a payload did nothing but the common turn: no
        Python ran, and no report or trace is due.
        """
        a = self.agent
        if self._kernel is None or type(payload) is not bytes:
            return None, None, []
        if self._call is None or a.clusters.centroids is not self._centroids:
            self._bind()
        call = self._call
        try:
            status, tick, inc, layout, largest, step = call(
                payload, incarnation, a._pending, a.step, a._recording, *self._args
            )
        except TypeError as err:  # an array of another type or layout: refused before any work
            log.warning("the compiled turn refused the batch's arrays (%s): Python from now", err)
            self._kernel = self._call = None
            return None, None, []
        a.step = step  # unchanged by a turn that only read or declined
        if largest >= self._centroids.shape[1]:  # as `EpsilonMeans.observe`: room for more
            a.clusters._ensure(largest + 1)  # new tables: the next turn binds them
        if status == WRITTEN:
            a._pending = True
            self._call = self._direct  # the binding checked: no dispatch from now
            return None, self.writer._buf, []
        self._call = None  # Python may run from here, and replace an array
        if status == DECLINED:
            return None, None, []
        sense = self.reader.sense_of(tick, inc, layout)
        if status == READ:
            return sense, None, []
        reports = a._ended(sense) if status == ENDED else []
        # after an evaluation's end the brain's tick is Python's; if the template could not
        # take the act (ACTED), the same tick again (its outputs are a function of the
        # genomes and readings), written by the codec
        return sense, self.writer.write(a._brain(sense, False)), reports
