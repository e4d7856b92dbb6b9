"""The world server: one World on the network, its lockstep or realtime clock, membership.

Before the first tick the world waits for ``--start-robots`` robots (at most
``--start-timeout`` seconds), so agents started together begin together however long each
takes to load; the launcher asks for all of them, and a restarted world waits for nobody.

The ``lockstep`` clock (DESIGN.md section 5) steps `Shard`s: the whole arena when it is
shared, each agent's robots in their own World when it is isolated. Per tick t of a shard:

1. membership changes are applied: an agent's liveliness token adds its robots (at their
   start poses), its disappearance removes them;
2. a batched `Sense` of tick t goes to every agent of the shard in the barrier;
3. the shard waits for each of those agents' `Act` of tick t, or ``--act-timeout`` (1 s): an
   agent that misses it leaves the barrier (its robots stand still) and gets a probe once a
   second, whose answer brings it back;
4. once they are all in, and no shard in the barrier is still at an earlier tick, the shard
   steps: robots whose act was an evaluation's last step get their `TraceMessage` published
   and, under protocol ``paper``, are put back at their start pose. Its senses of t + 1 go
   out at once.

So every shard of the barrier is at the barrier's tick or one ahead, and in an isolated arena
the world steps one agent's robots while the other agents are still computing their acts;
each robot still gets exactly one act per step, in order, so runs are the same.

The ``realtime`` clock ticks at ``--rate`` and applies each robot's latest command instead of
waiting. Under either clock an evaluation whose last act was never stepped (dropped as late,
or replaced by a later one) still ends, at the next step, so every evaluation is traced once.
Malformed or foreign messages are dropped, counted by kind and logged once per kind; the
counters are in the `WorldStatus` published every second.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from swarm_protocol import codec
from swarm_protocol import node as znode
from swarm_protocol.config import RunConfig, load_sections, load_toml
from swarm_protocol.errors import MessageError, SwarmError
from swarm_protocol.grants import Grants
from swarm_protocol.keys import Keys
from swarm_protocol.messages import (
    Act,
    ObserverProgress,
    Sense,
    TraceMessage,
    WorldSnapshot,
    WorldStatus,
)
from swarm_protocol.pending import Pending
from swarm_protocol.robot import RobotConfig
from world_server.shard import Shard
from world_server.world import World, WorldConfig

log = logging.getLogger("world_server")
# traces kept for an observer that is away (0.1-2 kB each): past this many unacknowledged
# ones the oldest go, counted as drops of kind "trace-unacknowledged"
PENDING_TRACES = 100_000
# how often the lockstep clock looks at its timers (act timeouts, probes, status)
HOUSEKEEPING_S = 0.02
# In an isolated arena an agent of this many robots or more is stepped on its own (`Shard`), as
# soon as its act is in, while the others compute. Stepping a World has a fixed cost, so agents
# of a few robots are stepped together. Measured on 2 cores (docs/results/benchmarks.md): own
# shards cost 33-50 % for 8 and 64 one-robot agents and 20-30 % for 8 agents of 16 robots, were
# even for 4 agents of 32, and gained about 10 % for 2 agents of 64 (single runs spread wider).
OWN_SHARD_ROBOTS = 32


@dataclass
class Member:
    """An agent in the run: its robots, their shard and their slots in it."""

    agent_id: str
    robot_ids: tuple[int, ...]
    shard: Shard
    index: np.ndarray
    publisher: zenoh.Publisher
    in_barrier: bool = True
    incarnation: int = 0
    sent_tick: int = -1  # the tick of the last sense sent to it
    deadline: float = math.inf  # when its act of `sent_tick` is overdue (lockstep)
    probed_at: float = 0.0
    probe_tick: int = -1
    finished: bool = False  # its robots did all their evaluations: no senses, no waiting

    @property
    def stepping(self) -> bool:
        """In the lockstep barrier: its shard waits for its acts."""
        return self.in_barrier and not self.finished


class Drops:
    """Dropped messages, counted by kind; each kind is logged once."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def add(self, err: MessageError) -> None:
        first = err.kind not in self.counts
        self.counts[err.kind] = self.counts.get(err.kind, 0) + 1
        if first:
            log.warning(
                "dropping a bad message (%s); further ones of this kind are counted silently: %s",
                err.kind,
                err.detail,
            )


class WorldNode:
    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        world: World,
        run: RunConfig,
        *,
        clock: str = "lockstep",
        rate_hz: float = 50.0,
        act_timeout_s: float = 1.0,
        send_position: bool = False,
        snapshot_every: int = 10,
        goal_radius_units: float = 20.0,
        start_robots: int = 0,
        start_timeout_s: float = 60.0,
        own_shard_robots: int = OWN_SHARD_ROBOTS,
        grants: Grants | None = None,
    ) -> None:
        """`world`: the shared arena's World, or in an isolated arena the empty World whose
        settings the shards' Worlds copy. In an isolated arena an agent of at least
        `own_shard_robots` robots gets a shard of its own; smaller ones share one. With
        `grants`, an agent joins only with robots it was granted."""
        self.session, self.keys, self.world, self.run = session, keys, world, run
        self.grants = grants
        self.start_robots, self.start_timeout_s = start_robots, start_timeout_s
        self.clock, self.rate_hz, self.act_timeout_s = clock, rate_hz, act_timeout_s
        self.send_position = send_position
        self.snapshot_every = snapshot_every
        self.goal_radius_units = goal_radius_units
        self.members: dict[str, Member] = {}
        self._robots: set[int] = set()  # the ids of every member's robots
        # a shared arena is one shard for everyone; an isolated one has a shard per agent
        self._shared = (
            Shard(world, goal_radius_units=goal_radius_units) if world.mode == "shared" else None
        )
        self.own_shard_robots = own_shard_robots
        self._pool: Shard | None = None  # an isolated arena's agents of fewer robots
        self._shards: dict[int, Shard] = {}  # id(shard) -> shard, in the order they came
        if self._shared is not None:
            self._shards[id(self._shared)] = self._shared
        # lockstep: the barrier tick is the lowest tick of the shards that wait for acts (those
        # with a member in the barrier); every such shard is at it or one ahead (`_advance`)
        self._stepping: dict[int, Shard] = {}  # id(shard) -> shard, for those that wait for acts
        self._dirty: dict[int, Shard] = {}  # shards an event may have made ready
        self._barrier: int | None = None  # the barrier tick `_advance` last saw
        self._housekeeping_at = 0.0
        self.drops = Drops()
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.tick = 0
        # A random epoch per world process, plus a join counter: the incarnation a Sense
        # carries changes whenever this world (or a restarted one) places an agent's robots.
        self._epoch = int.from_bytes(os.urandom(5), "little") << 16
        self._joins = 0
        # every published trace the observer has not acknowledged, re-sent if it restarts or
        # if it is overdue (`_each_second`)
        self._history: Pending[bytes] = Pending(PENDING_TRACES)
        # overdue traces are re-sent to an observer that is there and missed them; one that is
        # away gets every trace it lacks when it comes back. A count, not a flag: a restarted
        # observer's token may appear before its old one is gone
        self._observers = 0
        self.stopping = False
        k = self.keys
        self._token = session.liveliness().declare_token(k.world_alive)
        self._acts = session.declare_subscriber(k.all_acts, self._on_act)
        self._alive = session.liveliness().declare_subscriber(
            k.all_agents_alive, self._on_alive, history=True
        )
        self._observer = session.liveliness().declare_subscriber(
            k.observer_alive, self._on_observer, history=True
        )
        self._progress = session.declare_subscriber(
            k.observer_progress,
            lambda s: self.events.put(("progress", "", s.payload.to_bytes())),
        )
        self._status_pub = session.declare_publisher(k.status)
        self._snapshot_pub = session.declare_publisher(
            k.snapshot, congestion_control=zenoh.CongestionControl.DROP
        )
        self._trace_pubs: dict[int, zenoh.Publisher] = {}
        self._ticks_at_status = 0
        self._tick_s: list[float] = []
        self._tick_started = time.perf_counter()
        self._status_time = time.monotonic()

    # -- callbacks only enqueue -----------------------------------------------------------------
    def _on_act(self, sample: zenoh.Sample) -> None:
        self.events.put(("act", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.events.put(("alive", sample.kind, str(sample.key_expr)))

    def _on_observer(self, sample: zenoh.Sample) -> None:
        self.events.put(("observer", sample.kind == zenoh.SampleKind.PUT))

    # -- membership -----------------------------------------------------------------------------
    def _join(self, key: str) -> None:
        try:
            agent_id, robots = self.keys.parse_agent_alive(key)
        except MessageError as err:
            self.drops.add(err)
            return
        if self.grants is not None and not self.grants.covers(agent_id, robots):
            # the router's access list should have refused this token: never join it
            self.drops.add(
                MessageError(
                    "robot-not-granted",
                    f"{agent_id} claims robots {list(robots)}; its grants cover "
                    f"{list(self.grants.agents.get(agent_id, ()))}",
                )
            )
            return
        if agent_id in self.members:
            self._leave(agent_id)  # a restarted agent: place its robots again
        taken = [r for r in robots if r in self._robots]
        if taken:
            self.drops.add(
                MessageError(
                    "robot-taken",
                    f"{agent_id} claims robots {taken}, already hosted by another agent",
                )
            )
            return
        shard = self._shared
        if shard is None and len(robots) < self.own_shard_robots:
            if self._pool is None:
                self._pool = self._new_shard()
            shard = self._pool
        elif shard is None:
            shard = self._new_shard()
        if id(shard) not in self._stepping:  # nobody steps it: it starts at the barrier's tick
            barrier = self._barrier_tick()
            shard.tick = max(shard.tick, self.tick if barrier is None else barrier)
        index = shard.add(robots)
        self._robots.update(robots)
        pub = self.session.declare_publisher(
            self.keys.sense(agent_id), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._joins += 1
        member = Member(agent_id, robots, shard, index, pub, incarnation=self._epoch + self._joins)
        self.members[agent_id] = member
        shard.members[agent_id] = member
        self._touch(shard)
        log.info("agent %s joined with robots %s", agent_id, list(robots))

    def _leave(self, agent_id: str) -> None:
        m = self.members.pop(agent_id, None)
        if m is None:
            return
        shard = m.shard
        shard.remove(m.index)
        self._robots.difference_update(m.robot_ids)
        del shard.members[agent_id]
        shard.waiting.discard(agent_id)
        if shard is not self._shared and shard is not self._pool:
            del self._shards[id(shard)]
        self._touch(shard)
        m.publisher.undeclare()
        log.info("agent %s left (robots %s)", agent_id, list(m.robot_ids))

    def _new_shard(self) -> Shard:
        """An empty shard of an isolated arena, with its own World."""
        shard = Shard(self.world.sibling(), goal_radius_units=self.goal_radius_units)
        self._shards[id(shard)] = shard
        return shard

    def _set_barrier(self, m: Member, inside: bool) -> None:
        m.in_barrier = inside
        m.shard.barrier_of[m.index] = inside
        if not inside:
            m.shard.waiting.discard(m.agent_id)
        self._touch(m.shard)

    def _touch(self, shard: Shard) -> None:
        """Its members or their barrier changed: recount it among the shards that wait for
        acts, and look at it again."""
        key = id(shard)
        if key in self._shards and any(m.stepping for m in shard.members.values()):
            self._stepping[key] = shard
        else:
            self._stepping.pop(key, None)
        self._dirty[key] = shard

    def _barrier_tick(self) -> int | None:
        return min(s.tick for s in self._stepping.values()) if self._stepping else None

    def _handle(self, event: tuple) -> None:
        kind = event[0]
        if kind == "observer":  # a token came (give that observer every trace it lacks) or went
            if not event[1]:
                self._observers = max(self._observers - 1, 0)
                return
            self._observers += 1
            for robot_id, _, payload in self._history:
                self._trace_pub(robot_id).put(payload)
            if self._history:
                log.info("re-sent %d unacknowledged traces to a new observer", len(self._history))
        elif kind == "progress":
            try:
                progress = codec.decode(event[2], "progress")
            except MessageError as err:
                self.drops.add(err)
                return
            assert isinstance(progress, ObserverProgress)
            self._history.acknowledge(progress.rows)
        elif kind == "alive":
            _, sample_kind, key = event
            if sample_kind == zenoh.SampleKind.PUT:
                self._join(key)
            else:
                try:
                    agent_id, _ = self.keys.parse_agent_alive(key)
                except MessageError as err:
                    self.drops.add(err)
                    return
                self._leave(agent_id)
        elif kind == "act":
            self._on_act_payload(event[1], event[2])

    def _on_act_payload(self, key: str, payload: bytes) -> None:
        try:
            agent_id = self.keys.agent_of(key, "act")
            member = self.members.get(agent_id)
            if member is None:
                raise MessageError("unknown-agent", f"act from {agent_id}, not a member")
            act = codec.decode(payload, "act", robot_ids=member.robot_ids)
        except MessageError as err:
            self.drops.add(err)
            return
        assert isinstance(act, Act)
        shard = member.shard
        if self.clock == "lockstep" and (act.tick != member.sent_tick or not member.in_barrier):
            if not member.in_barrier and act.tick == member.probe_tick:
                self._rejoin(member)
            elif not member.in_barrier:
                pass  # an older answer of a slow agent: wait for the probe's
            else:
                self.drops.add(
                    MessageError(
                        "stale-act",
                        f"act of tick {act.tick} from {agent_id} at tick {member.sent_tick}",
                    )
                )
            return
        shard.take_act(member.index, act)
        shard.waiting.discard(agent_id)
        if act.done.all() and not member.finished:
            # the agent now only waits for the observer: waiting for its acts would stall
            # every other robot for the act timeout
            member.finished = True
            self._set_barrier(member, False)
            log.info("agent %s finished: out of the barrier", agent_id)
        if not shard.waiting:  # the shard's last act of its tick: it may step now
            self._dirty[id(shard)] = shard

    def _rejoin(self, m: Member) -> None:
        """A member out of the barrier answered its probe: it is back from the next tick of
        its shard (whose commands of the probe's tick were zero: its robots stood still)."""
        shard = m.shard
        if id(shard) not in self._stepping:
            # its shard stood still meanwhile: go on at the barrier's tick (or the next one)
            barrier = self._barrier_tick()
            shard.tick = max(shard.tick + 1, barrier if barrier is not None else 0)
        self._set_barrier(m, True)
        log.info("agent %s is back in the barrier", m.agent_id)

    # -- the clock -----------------------------------------------------------------------------
    def serve(self) -> None:
        self._wait_for_start()
        self._wait_for_members()
        if self.clock == "lockstep":
            self._serve_lockstep()
        else:
            self._serve_realtime()

    def _serve_lockstep(self) -> None:
        """Event by event: a shard steps once every agent of its tick answered and no shard
        that waits for acts is behind it; its senses for the next tick go out at once. In an
        isolated arena, so, the world steps one agent's robots while the others compute."""
        while not self.stopping:
            self._drain()
            if not self.members:
                self._wait_for_members()
                continue
            self._advance()
            now = time.monotonic()
            if now >= self._housekeeping_at:  # timers, a few times per act timeout
                self._housekeeping_at = now + HOUSEKEEPING_S
                self._expire(now)
                self._probe(now)
                self._advance()
                self._each_second()
            wait = max(self._housekeeping_at - time.monotonic(), 0.0)
            try:
                event = self.events.get(timeout=wait)
            except queue.Empty:
                continue
            self._handle(event)

    def _advance(self) -> None:
        """Step every shard that can, each followed at once by its senses for the next tick,
        until none can."""
        while True:
            barrier = self._barrier_tick()
            if barrier != self._barrier:
                if barrier is not None and self._barrier is not None and barrier > self._barrier:
                    self._ticked(barrier - 1)  # the last shard of that tick stepped, or left
                self._barrier = barrier
                self._dirty.update(self._shards)  # every shard may be ready now
            if not self._dirty:
                return
            _, shard = self._dirty.popitem()
            if id(shard) not in self._shards:
                continue
            self._send_due(shard)
            if shard.waiting or id(shard) not in self._stepping or shard.tick != barrier:
                continue
            self._step_shard(shard)
            self._send_due(shard)  # before any other shard steps: its agents compute meanwhile

    def _send_due(self, shard: Shard) -> None:
        """A sense of the shard's tick to every member of the barrier that has none yet."""
        now = time.monotonic()
        for m in shard.members.values():
            if m.stepping and m.sent_tick != shard.tick:
                self._send(m, shard.tick)
                shard.waiting.add(m.agent_id)
                m.deadline = now + self.act_timeout_s

    def _probe(self, now: float) -> None:
        """One probe a second to each member out of the barrier: its answer brings it back
        (more could fill a frozen agent's queue and block us). A probe's tick is one no
        earlier sense to that member had, so a late act is not taken for its answer: a
        shard nobody steps moves on by one tick first (its robots stand still)."""
        for m in self.members.values():
            if m.in_barrier or m.finished or now - m.probed_at < 1.0:
                continue
            shard = m.shard
            if shard.tick <= m.sent_tick:
                if id(shard) in self._stepping:
                    continue  # its shard steps: probe at its next tick
                shard.tick = m.sent_tick + 1
            m.probed_at, m.probe_tick = now, shard.tick
            self._send(m, shard.tick)

    def _expire(self, now: float) -> None:
        for m in list(self.members.values()):
            if m.stepping and m.agent_id in m.shard.waiting and now >= m.deadline:
                self._set_barrier(m, False)
                log.warning(
                    "agent %s missed tick %d: out of the barrier until it answers",
                    m.agent_id,
                    m.sent_tick,
                )

    def _ticked(self, tick: int) -> None:
        """Every shard that waits for acts has stepped `tick`."""
        self.tick = max(self.tick, tick + 1)
        now = time.perf_counter()
        self._tick_s.append(now - self._tick_started)
        self._tick_started = now
        if self.snapshot_every and tick % self.snapshot_every == 0:
            self._publish_snapshot(tick)

    def _serve_realtime(self) -> None:
        """At ``rate_hz``, every robot steps with its agent's latest command."""
        period = 1.0 / self.rate_hz
        next_tick = time.monotonic()
        while not self.stopping:
            self._drain()
            if not self.members:
                self._wait_for_members()
                continue
            for m in self.members.values():
                if not m.finished:
                    self._send(m, self.tick)
            next_tick += period
            while (remaining := next_tick - time.monotonic()) > 0 and not self.stopping:
                try:
                    self._handle(self.events.get(timeout=remaining))
                except queue.Empty:
                    break
            for shard in self._shards.values():
                shard.tick = self.tick
                self._step_shard(shard)
            self._dirty.clear()
            self._ticked(self.tick)
            self._each_second()

    def _wait_for_start(self) -> None:
        """Before the first tick, wait for ``start_robots`` robots (at most ``start_timeout_s``),
        so agents that start together also begin together, however long each takes to load."""
        if self.start_robots <= 0:
            return
        joined = self._wait(
            lambda: len(self._robots) >= self.start_robots,
            time.monotonic() + self.start_timeout_s,
        )
        if joined:
            log.info("%d robots joined: the clock starts", len(self._robots))
        elif not self.stopping:
            log.warning(
                "%d of %d robots joined within %.0f s: starting without the others",
                len(self._robots),
                self.start_robots,
                self.start_timeout_s,
            )

    def _wait_for_members(self) -> None:
        self._wait(lambda: bool(self.members))

    def _wait(self, done: Callable[[], bool], deadline: float = math.inf) -> bool:
        """Handle events (status every 0.2 s when idle) until `done`; False if the deadline
        or a stop came first."""
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self.stopping:
                return False
            try:
                self._handle(self.events.get(timeout=min(remaining, 0.2)))
            except queue.Empty:
                self._each_second()
        return True

    def _drain(self) -> None:
        while True:
            try:
                self._handle(self.events.get_nowait())
            except queue.Empty:
                return

    def _send(self, m: Member, tick: int) -> None:
        shard, index = m.shard, m.index
        # where the robot ended the last step, before any reset: a novelty robot's end point
        xy = shard.stepped_xy[index] if self.send_position else None
        sense = Sense(
            tick,
            m.robot_ids,
            shard.readings[index],
            shard.trans[index],
            shard.rot[index],
            xy,
            m.incarnation,
        )
        m.sent_tick = tick
        m.publisher.put(codec.encode(sense))

    def _step_shard(self, shard: Shard) -> None:
        ended = shard.step(steps=self.run.steps, reset_ends=self.run.protocol == "paper")
        if self.clock == "lockstep":
            shard.commands[:] = 0.0  # robots of agents out of the barrier stand still
        for e in ended:
            trace = e.trace
            msg = TraceMessage(
                e.robot_id,
                e.evaluation,
                e.tick,
                trace.fine_cells,
                trace.end_xy,
                trace.end_heading_rad,
                trace.goal_distance_units,
                trace.goal_reached,
                trace.path_units,
            )
            payload = codec.encode(msg)
            self._trace_pub(e.robot_id).put(payload)
            if not self._history.add(e.robot_id, e.evaluation, payload, time.monotonic()):
                self.drops.add(
                    MessageError(
                        "trace-unacknowledged",
                        f"the observer has acknowledged none of the last {PENDING_TRACES} "
                        "traces; the oldest are no longer kept for it",
                    )
                )

    def _trace_pub(self, robot_id: int) -> zenoh.Publisher:
        pub = self._trace_pubs.get(robot_id)
        if pub is None:
            pub = self.session.declare_publisher(self.keys.trace(robot_id))
            self._trace_pubs[robot_id] = pub
        return pub

    def _publish_snapshot(self, tick: int) -> None:
        """Every robot's pose after the step of `tick`. Called as the barrier passes `tick`,
        before any shard steps further: every shard's last step is `tick` (or, for one nobody
        steps, its robots stood still since)."""
        if not self.members:
            return
        ids, xy, heading = [], [], []
        for shard in self._shards.values():
            for m in shard.members.values():
                ids.extend(m.robot_ids)
                xy.append(shard.world.xy[m.index])
                heading.append(shard.world.heading_rad[m.index])
        order = np.argsort(ids, kind="stable")
        snap = WorldSnapshot(
            tick,
            tuple(int(ids[i]) for i in order),
            np.concatenate(xy)[order],
            np.concatenate(heading)[order],
        )
        self._snapshot_pub.put(codec.encode(snap))

    def _each_second(self) -> None:
        """The status, and again the traces the observer has long left unconfirmed."""
        now = time.monotonic()
        if now - self._status_time < 1.0:
            return
        overdue = self._history.overdue(now) if self._observers else []
        for robot_id, _, payload in overdue:
            self._trace_pub(robot_id).put(payload)
        if overdue:
            log.info("re-sent %d traces the observer has not confirmed", len(overdue))
        self._publish_status(now)

    def _publish_status(self, now: float) -> None:
        rate = (self.tick - self._ticks_at_status) / max(now - self._status_time, 1e-9)
        self._ticks_at_status, self._status_time = self.tick, now
        durations = np.array(self._tick_s) * 1e3 if self._tick_s else np.zeros(1)
        self._tick_s.clear()
        p50, p99 = np.percentile(durations, [50, 99])
        status = WorldStatus(
            self.tick,
            tuple(sorted(self._robots)),
            tuple(sorted(self.members)),
            float(rate),
            self.clock,
            dict(self.drops.counts),
            float(p50),
            float(p99),
        )
        self._status_pub.put(codec.encode(status))

    def close(self) -> None:
        self._publish_status(time.monotonic())


def main(argv: list[str] | None = None) -> int:
    p = znode.node_parser("python -m world_server", __doc__, role="router")
    p.add_argument("--config", type=Path, default=None, help="the run's config.toml")
    p.add_argument("--arena", default=None, help="override [world] arena")
    p.add_argument("--mode", choices=("isolated", "shared"), default=None)
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--rate", type=float, default=50.0, help="realtime ticks per second")
    p.add_argument("--act-timeout", type=float, default=1.0, help="lockstep wait, seconds")
    p.add_argument(
        "--send-position",
        action="store_true",
        help="send each robot its position (the novelty fitness needs it)",
    )
    p.add_argument("--snapshot-every", type=int, default=10, help="ticks between snapshots")
    p.add_argument(
        "--start-robots",
        type=int,
        default=0,
        help="before the first tick, wait until this many robots joined (0: start at once)",
    )
    p.add_argument(
        "--start-timeout", type=float, default=60.0, help="longest wait for --start-robots, s"
    )
    p.add_argument(
        "--own-shard-robots",
        type=int,
        default=OWN_SHARD_ROBOTS,
        help="isolated arena: an agent of this many robots or more is stepped on its own, "
        "as soon as its act is in (default %(default)s)",
    )
    p.add_argument(
        "--grants",
        type=Path,
        default=None,
        metavar="AGENTS.json",
        help="a secured deployment's agents.json: an agent joins only with its granted robots",
    )
    args = p.parse_args(argv)
    if args.own_shard_robots < 1:
        p.error(f"--own-shard-robots must be >= 1, got {args.own_shard_robots}")
    znode.setup_logging(args.log_level, "world")
    try:
        cfg = load_sections(
            args.config, {"world": WorldConfig, "robot": RobotConfig, "run": RunConfig}
        )
        world_cfg, robot, run = cfg["world"], cfg["robot"], cfg["run"]
        # the goal radius is a [metrics] number (the observer's table, validated by the
        # launcher); the world needs it to say whether a trace reached the goal
        raw_metrics = (load_toml(args.config) if args.config else {}).get("metrics", {})
        goal_radius = float(raw_metrics.get("goal_radius_units", 20.0))
        if args.arena or args.mode:
            world_cfg = WorldConfig(
                args.arena or world_cfg.arena,
                args.mode or world_cfg.mode,
                world_cfg.sensors,
                world_cfg.physics,
            )
        world = World.from_config(world_cfg, robot)
        grants = Grants.load(args.grants) if args.grants else None
        keys = Keys(args.run_id)
        session = znode.open_session(znode.options_from_args(args, role="router"))
    except (SwarmError, ValueError, ConnectionError) as exc:
        print(f"world_server: {exc}", file=sys.stderr)
        return 2
    node = None
    try:
        node = WorldNode(
            session,
            keys,
            world,
            run,
            clock=args.clock,
            rate_hz=args.rate,
            act_timeout_s=args.act_timeout,
            send_position=args.send_position,
            snapshot_every=args.snapshot_every,
            goal_radius_units=goal_radius,
            start_robots=args.start_robots,
            start_timeout_s=args.start_timeout,
            own_shard_robots=args.own_shard_robots,
            grants=grants,
        )

        def stop(signum: int, frame: object) -> None:
            node.stopping = True

        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)
        print(f"READY world {world.arena.name} {world.mode} {args.clock}", flush=True)
        node.serve()
        return 0
    finally:
        if node is not None:
            node.close()
        session.close()
