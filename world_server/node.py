"""The world server: one World on the network, its lockstep or realtime clock, membership.

Before the first tick the world waits for ``--start-robots`` robots (at most
``--start-timeout`` seconds), so agents started together begin together however long each
takes to load; the launcher asks for all of them, and a restarted world waits for nobody.

Loop of the ``lockstep`` clock (DESIGN.md section 5), per tick t:

1. membership changes are applied: an agent's liveliness token adds its robots (at their
   start poses), its disappearance removes them;
2. a batched `Sense` goes to every agent of the barrier;
3. the world waits for every agent's `Act` of tick t, or ``--act-timeout`` (1 s): an agent that
   misses it leaves the barrier (its robots stand still) until its late act arrives;
4. the world steps; robots whose act was an evaluation's last step get their `TraceMessage`
   published and, under protocol ``paper``, are put back at their start pose.

The ``realtime`` clock ticks at ``--rate`` and applies each robot's latest command instead of
waiting. Malformed or foreign messages are dropped, counted by kind and logged once per kind;
the counters are in the `WorldStatus` published every second.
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
from world_server.trace import VisitTracker
from world_server.world import World, WorldConfig

log = logging.getLogger("world_server")
# traces kept for an observer that is away (0.1-2 kB each): past this many unacknowledged
# ones the oldest go, counted as drops of kind "trace-unacknowledged"
PENDING_TRACES = 100_000


@dataclass
class Member:
    """An agent in the run: its robots and their world indices."""

    agent_id: str
    robot_ids: tuple[int, ...]
    index: np.ndarray
    publisher: zenoh.Publisher
    in_barrier: bool = True
    incarnation: int = 0
    probed_at: float = 0.0
    probe_tick: int = -1
    finished: bool = False  # its robots did all their evaluations: no senses, no waiting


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
    ) -> None:
        self.session, self.keys, self.world, self.run = session, keys, world, run
        self.start_robots, self.start_timeout_s = start_robots, start_timeout_s
        self.clock, self.rate_hz, self.act_timeout_s = clock, rate_hz, act_timeout_s
        self.send_position = send_position
        self.snapshot_every = snapshot_every
        self.tracker = VisitTracker(world.arena, 0, goal_radius_units=goal_radius_units)
        self.members: dict[str, Member] = {}
        self.robot_index: dict[int, int] = {}
        self.drops = Drops()
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.tick = 0
        # A random epoch per world process, plus a join counter: the incarnation a Sense
        # carries changes whenever this world (or a restarted one) places an agent's robots.
        self._epoch = int.from_bytes(os.urandom(5), "little") << 16
        self._joins = 0
        # every published trace the observer has not acknowledged, re-sent if it restarts
        self._history: Pending[bytes] = Pending(PENDING_TRACES)
        self.stopping = False
        k = self.keys
        self._trans = np.zeros(0)
        self._rot = np.zeros(0)
        self._readings = np.zeros((0, 8))
        self._commands = np.zeros((0, 2))
        self._stepped_xy = np.zeros((0, 2))
        # per world slot: the robot there and what its agent's last act said
        self._step_of = np.zeros(0, np.int64)
        self._eval_of = np.zeros(0, np.int64)
        self._done_of = np.zeros(0, bool)
        self._barrier_of = np.zeros(0, bool)
        self._robot_of = np.zeros(0, np.int64)
        self._token = session.liveliness().declare_token(k.world_alive)
        self._acts = session.declare_subscriber(k.all_acts, self._on_act)
        self._alive = session.liveliness().declare_subscriber(
            k.all_agents_alive, self._on_alive, history=True
        )
        self._observer = session.liveliness().declare_subscriber(
            k.observer_alive, self._on_observer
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
        self._status_time = time.monotonic()

    # -- callbacks only enqueue -----------------------------------------------------------------
    def _on_act(self, sample: zenoh.Sample) -> None:
        self.events.put(("act", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.events.put(("alive", sample.kind, str(sample.key_expr)))

    def _on_observer(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.events.put(("observer",))

    # -- membership -----------------------------------------------------------------------------
    def _join(self, key: str) -> None:
        try:
            agent_id, robots = self.keys.parse_agent_alive(key)
        except MessageError as err:
            self.drops.add(err)
            return
        if agent_id in self.members:
            self._leave(agent_id)  # a restarted agent: place its robots again
        taken = [r for r in robots if r in self.robot_index]
        if taken:
            self.drops.add(
                MessageError(
                    "robot-taken",
                    f"{agent_id} claims robots {taken}, already hosted by another agent",
                )
            )
            return
        index = np.array([self.world.add_robot(start_slot=r) for r in robots], dtype=np.int64)
        self._grow()
        for r, i in zip(robots, index, strict=True):
            self.robot_index[r] = int(i)
            self.tracker.clear(int(i))
        pub = self.session.declare_publisher(
            self.keys.sense(agent_id), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._joins += 1
        self.members[agent_id] = Member(
            agent_id, robots, index, pub, in_barrier=True, incarnation=self._epoch + self._joins
        )
        self._robot_of[index] = robots
        self._step_of[index] = -1
        self._eval_of[index] = 0
        self._done_of[index] = False
        self._barrier_of[index] = True
        self._trans[index] = 0.0
        self._rot[index] = 0.0
        self._readings[index] = self.world.sense()[index]
        self._stepped_xy[index] = self.world.xy[index]
        log.info("agent %s joined with robots %s", agent_id, list(robots))

    def _leave(self, agent_id: str) -> None:
        m = self.members.pop(agent_id, None)
        if m is None:
            return
        for r, i in zip(m.robot_ids, m.index, strict=True):
            self.world.remove_robot(int(i))
            self.robot_index.pop(r, None)
        self._robot_of[m.index] = -1
        self._step_of[m.index] = -1
        self._barrier_of[m.index] = False
        m.publisher.undeclare()
        log.info("agent %s left (robots %s)", agent_id, list(m.robot_ids))

    def _grow(self) -> None:
        n = self.world.capacity
        if len(self._trans) < n:
            extra = n - len(self._trans)
            self._trans = np.concatenate([self._trans, np.zeros(extra)])
            self._rot = np.concatenate([self._rot, np.zeros(extra)])
            self._readings = np.vstack([self._readings, np.ones((extra, 8))])
            self._stepped_xy = np.vstack([self._stepped_xy, np.zeros((extra, 2))])
            self._commands = np.vstack([self._commands, np.zeros((extra, 2))])
            self._step_of = np.concatenate([self._step_of, np.full(extra, -1)])
            self._eval_of = np.concatenate([self._eval_of, np.zeros(extra, np.int64)])
            self._done_of = np.concatenate([self._done_of, np.zeros(extra, bool)])
            self._barrier_of = np.concatenate([self._barrier_of, np.zeros(extra, bool)])
            self._robot_of = np.concatenate([self._robot_of, np.full(extra, -1)])
            self.tracker.resize(n)

    def _handle(self, event: tuple, *, waiting: set[str] | None = None) -> None:
        kind = event[0]
        if kind == "observer":  # a (re)started observer: send it the unacknowledged traces
            for robot_id, _, payload in self._history:
                self._trace_pub(robot_id).put(payload)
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
                if waiting is not None:
                    waiting.discard(agent_id)
        elif kind == "act":
            self._on_act_payload(event[1], event[2], waiting)

    def _on_act_payload(self, key: str, payload: bytes, waiting: set[str] | None) -> None:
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
        if self.clock == "lockstep" and act.tick != self.tick:
            if not member.in_barrier and act.tick == member.probe_tick:
                member.in_barrier = True  # it answered the probe: back at the next tick
                self._barrier_of[member.index] = True
                log.info("agent %s is back in the barrier", agent_id)
            elif not member.in_barrier:
                pass  # an older answer of a slow agent: wait for the probe's
            else:
                self.drops.add(
                    MessageError(
                        "stale-act", f"act of tick {act.tick} from {agent_id} at tick {self.tick}"
                    )
                )
            return
        self._commands[member.index] = act.commands
        self._step_of[member.index] = act.step
        self._eval_of[member.index] = act.evaluation
        self._done_of[member.index] = act.done
        if act.done.all() and not member.finished:
            # the agent now only waits for the observer: waiting for its acts would stall
            # every other robot for the act timeout
            member.finished, member.in_barrier = True, False
            self._barrier_of[member.index] = False
            log.info("agent %s finished: out of the barrier", agent_id)
        if waiting is not None:
            waiting.discard(agent_id)

    # -- the clock -----------------------------------------------------------------------------
    def serve(self) -> None:
        self._wait_for_start()
        self._wait_for_members()
        period = 1.0 / self.rate_hz
        next_tick = time.monotonic()
        while not self.stopping:
            self._drain()
            if not self.members:
                self._wait_for_members()
                continue
            started = time.perf_counter()
            self._send_senses()
            if self.clock == "lockstep":
                self._collect_acts()
            else:
                next_tick += period
                while (remaining := next_tick - time.monotonic()) > 0 and not self.stopping:
                    try:
                        self._handle(self.events.get(timeout=remaining))
                    except queue.Empty:
                        break
            self._step()
            self._tick_s.append(time.perf_counter() - started)
            self._publish_status()

    def _wait_for_start(self) -> None:
        """Before the first tick, wait for ``start_robots`` robots (at most ``start_timeout_s``),
        so agents that start together also begin together, however long each takes to load."""
        if self.start_robots <= 0:
            return
        joined = self._wait(
            lambda: len(self.robot_index) >= self.start_robots,
            time.monotonic() + self.start_timeout_s,
        )
        if joined:
            log.info("%d robots joined: the clock starts", len(self.robot_index))
        elif not self.stopping:
            log.warning(
                "%d of %d robots joined within %.0f s: starting without the others",
                len(self.robot_index),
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
                self._publish_status()
        return True

    def _drain(self) -> None:
        while True:
            try:
                self._handle(self.events.get_nowait())
            except queue.Empty:
                return

    def _send_senses(self) -> None:
        now = time.monotonic()
        for m in self.members.values():
            if m.finished:
                continue
            if self.clock == "lockstep" and not m.in_barrier:
                if now - m.probed_at < 1.0:
                    continue
                m.probed_at, m.probe_tick = now, self.tick  # one probe a second: its answer
                # brings the agent back; more could fill a frozen agent's queue and block us
            # where the robot ended the last step, before any reset: a novelty robot's end point
            xy = self._stepped_xy[m.index] if self.send_position else None
            sense = Sense(
                self.tick,
                m.robot_ids,
                self._readings[m.index],
                self._trans[m.index],
                self._rot[m.index],
                xy,
                m.incarnation,
            )
            m.publisher.put(codec.encode(sense))

    def _collect_acts(self) -> None:
        waiting = {a for a, m in self.members.items() if m.in_barrier}
        self._commands[:] = 0.0
        deadline = time.monotonic() + self.act_timeout_s
        while waiting and not self.stopping:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                for agent_id in waiting:
                    member = self.members.get(agent_id)
                    if member is not None:
                        member.in_barrier = False
                        self._barrier_of[member.index] = False
                        log.warning(
                            "agent %s missed tick %d: out of the barrier until it answers",
                            agent_id,
                            self.tick,
                        )
                return
            try:
                self._handle(self.events.get(timeout=remaining), waiting=waiting)
            except queue.Empty:
                continue

    def _step(self) -> None:
        if self.world.capacity == 0 or not self.world.active.any():
            self.tick += 1
            return
        res = self.world.step(self._commands)
        full = self.world.active.all()  # else removed robots' rows are NaN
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
        # every robot whose act was its evaluation's last step, in one pass over the slots
        ends = np.flatnonzero(
            (self._step_of == self.run.steps - 1) & ~self._done_of & self._barrier_of
        )
        for i in ends:
            robot_id = int(self._robot_of[i])
            trace = self.tracker.finish(int(i), res.xy[i], res.heading_rad[i])
            msg = TraceMessage(
                robot_id,
                int(self._eval_of[i]),
                self.tick,
                trace.fine_cells,
                trace.end_xy,
                trace.end_heading_rad,
                trace.goal_distance_units,
                trace.goal_reached,
                trace.path_units,
            )
            payload = codec.encode(msg)
            self._trace_pub(robot_id).put(payload)
            if not self._history.add(robot_id, int(self._eval_of[i]), payload):
                self.drops.add(
                    MessageError(
                        "trace-unacknowledged",
                        f"the observer has acknowledged none of the last {PENDING_TRACES} "
                        "traces; the oldest are no longer kept for it",
                    )
                )
        self._step_of[ends] = -1  # handled: a stalled agent's old act must not end it twice
        if len(ends) and self.run.protocol == "paper":
            self.world.reset(ends)
            readings = self.world.sense()
        self._readings = readings if full else np.where(np.isnan(readings), 1.0, readings)
        self._trans, self._rot = trans, rot
        self._stepped_xy = xy
        if self.snapshot_every and self.tick % self.snapshot_every == 0:
            self._publish_snapshot()
        self.tick += 1

    def _trace_pub(self, robot_id: int) -> zenoh.Publisher:
        pub = self._trace_pubs.get(robot_id)
        if pub is None:
            pub = self.session.declare_publisher(self.keys.trace(robot_id))
            self._trace_pubs[robot_id] = pub
        return pub

    def _publish_snapshot(self) -> None:
        ids = tuple(sorted(self.robot_index))
        if not ids:
            return
        idx = np.array([self.robot_index[r] for r in ids])
        snap = WorldSnapshot(self.tick, ids, self.world.xy[idx], self.world.heading_rad[idx])
        self._snapshot_pub.put(codec.encode(snap))

    def _publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._status_time < 1.0:
            return
        rate = (self.tick - self._ticks_at_status) / max(now - self._status_time, 1e-9)
        self._ticks_at_status, self._status_time = self.tick, now
        durations = np.array(self._tick_s) * 1e3 if self._tick_s else np.zeros(1)
        self._tick_s.clear()
        p50, p99 = np.percentile(durations, [50, 99])
        status = WorldStatus(
            self.tick,
            tuple(sorted(self.robot_index)),
            tuple(sorted(self.members)),
            float(rate),
            self.clock,
            dict(self.drops.counts),
            float(p50),
            float(p99),
        )
        self._status_pub.put(codec.encode(status))

    def close(self) -> None:
        self._publish_status(force=True)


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
    args = p.parse_args(argv)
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
