"""The world server: the Zenoh shell around a run's world.

It turns what arrives into the clock's events (an agent's liveliness token: `Joined` or
`Left`; an act: `ActIn`; its own timers: `Timer`), carries out the commands the `Clock`
returns on the shards' `WorldLoop`s (place an agent's robots, take an act, step, send a
sense), publishes each ended evaluation's trace (kept in an `Outbox` until the observer
confirms it, and sent again if it does not), a snapshot of every robot every few ticks and
its status every second. When to step is `world_server.clock`; what a step does,
`world_server.loop`. Malformed or foreign messages are dropped, counted by kind and logged
once per kind; the counts are in the status.
"""

from __future__ import annotations

import logging
import os
import queue
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from swarm_protocol import codec, tickwire
from swarm_protocol import node as znode
from swarm_protocol.config import RunConfig, load_sections, load_toml
from swarm_protocol.drops import Drops
from swarm_protocol.errors import ConfigError, MessageError, SwarmError
from swarm_protocol.grants import Grants
from swarm_protocol.kept import read_traces, write_traces
from swarm_protocol.keys import Keys
from swarm_protocol.messages import (
    ObserverProgress,
    TraceMessage,
    WorldSnapshot,
    WorldStatus,
    config_hash,
)
from swarm_protocol.outbox import Outbox
from swarm_protocol.robot import RobotConfig
from swarm_protocol.served import sms_every
from world_server.clock import Clock, Joined, Left, Timer
from world_server.loop import Ended
from world_server.shards import Shards
from world_server.world import World, WorldConfig

log = logging.getLogger("world_server")
# traces kept for an observer that is away (0.1-2 kB each): past this many unacknowledged
# ones the oldest go, counted as drops of kind "trace-unacknowledged"
PENDING_TRACES = 100_000
# in the run directory (--keep-dir): the traces the observer had not confirmed at the last stop
KEPT_TRACES = "world-traces.bin"
# In an isolated arena an agent of this many robots or more is stepped on its own, as soon as
# its act is in, while the others compute. Stepping a World has a fixed cost, so agents of a
# few robots are stepped together. Measured on 2 cores (docs/results/benchmarks.md): own
# shards cost 33-50 % for 8 and 64 one-robot agents and 20-30 % for 8 agents of 16 robots, were
# even for 4 agents of 32, and gained about 10 % for 2 agents of 64 (single runs spread wider).
OWN_SHARD_ROBOTS = 32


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
        sms_every: int = 0,
        keep_dir: Path | None = None,
    ) -> None:
        """`world`: the shared arena's World, or in an isolated arena the empty World whose
        settings the shards' Worlds copy. With `grants`, an agent joins only with robots it
        was granted. With `keep_dir`, the traces the observer has not confirmed when the
        node closes are kept there for the next world of the run (`_load_kept`)."""
        self.session, self.keys = session, keys
        self.clock_name = clock
        self.grants = grants
        self.snapshot_every = snapshot_every
        self.sms_every = sms_every  # the traces of these evaluations carry the robot's path
        self.drops = Drops(log)
        now = time.monotonic()
        self.epoch = int.from_bytes(os.urandom(5), "little") << 16
        self.clock = Clock(
            clock=clock,
            arena_mode=world.mode,
            act_timeout_s=act_timeout_s,
            rate_hz=rate_hz,
            own_shard_robots=own_shard_robots,
            start_robots=start_robots,
            start_timeout_s=start_timeout_s,
            # a random epoch per world process: the incarnation a Sense carries changes
            # whenever this world (or a restarted one) places an agent's robots
            epoch=self.epoch,
            drops=self.drops,
            now=now,
        )
        self.shards = Shards(
            world,
            run,
            goal_radius_units=goal_radius_units,
            hold_commands=clock == "realtime",
            send_position=send_position,
            on_payload=self._publish_sense,
            on_ended=self._publish_trace,
            on_ticked=self._ticked,
            on_joined=self._declare_sense,
            on_left=self._undeclare_sense,
            record_paths=sms_every > 0,
        )
        self._sense_pubs: dict[str, zenoh.Publisher] = {}
        # each hosted agent's acts are read, and its senses written, in one compiled call each
        # (tickwire), by the reader and writer its `Hosted` holds
        tickwire.load()  # the kernels, before the first tick
        # the agent id of each hosted agent's act key: parsing the key of every act costs more
        # than the lookup (a pure memo; an agent's entry goes when it leaves)
        self._act_agent: dict[str, str] = {}
        self.outbox: Outbox[bytes] = Outbox(PENDING_TRACES)
        self.keep_dir = keep_dir
        self._load_kept(now)
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.stopping = False
        k = self.keys
        self._token = session.liveliness().declare_token(k.world_alive)
        self._subs = [
            session.declare_subscriber(k.all_acts, self._on_act),
            session.liveliness().declare_subscriber(
                k.all_agents_alive, self._on_alive, history=True
            ),
            session.liveliness().declare_subscriber(
                k.observer_alive, self._on_observer, history=True
            ),
            session.declare_subscriber(
                k.observer_progress, lambda s: self.events.put(("progress", s.payload.to_bytes()))
            ),
        ]
        self._status_pub = session.declare_publisher(k.status)
        self._snapshot_pub = session.declare_publisher(
            k.snapshot, congestion_control=zenoh.CongestionControl.DROP
        )
        self._trace_pubs: dict[int, zenoh.Publisher] = {}
        self._ticks_at_status = 0
        self._tick_s: list[float] = []
        self._tick_started = time.perf_counter()
        self._status_time = now
        self._started_said = False  # the status that the clock has started has gone out
        self._finished_said = False  # the status that every member has finished has gone out

    # -- callbacks only enqueue -----------------------------------------------------------------
    def _on_act(self, sample: zenoh.Sample) -> None:
        self.events.put(("act", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.events.put(("alive", sample.kind == zenoh.SampleKind.PUT, str(sample.key_expr)))

    def _on_observer(self, sample: zenoh.Sample) -> None:
        self.events.put(("observer", sample.kind == zenoh.SampleKind.PUT))

    # -- events in, commands out ----------------------------------------------------------------
    def serve(self) -> None:
        clock = self.clock
        due = clock.next_timer()  # an act never moves it: looked at again after other events
        while not self.stopping:  # once an event (every act): each check inline
            now = time.monotonic()
            if now >= due:
                self.shards.carry_out(clock.handle(Timer(), now))
                due = clock.next_timer()
            if now - self._status_time >= 1.0:
                self._each_second(now)
            wait = min(max(due - now, 0.0), 0.2)
            try:
                event = self.events.get(timeout=wait)
            except queue.Empty:
                continue
            self._handle(event, time.monotonic())
            if event[0] != "act":
                due = clock.next_timer()
            if not self._started_said and self.clock.started:
                # at once, not within the second: a short run may end before its first
                # status, and the launcher would never see that every robot joined
                self._started_said = True
                self._publish_status(time.monotonic())
            if self.clock.all_finished != self._finished_said:
                # the run's last tick, with every robot still in: its agents leave next
                self._finished_said = not self._finished_said
                if self._finished_said:
                    self._publish_status(time.monotonic())

    def _handle(self, event: tuple, now: float) -> None:
        kind = event[0]
        if kind == "act":
            try:
                agent_id = self._act_agent.get(event[1]) or self.keys.agent_of(event[1], "act")
                hosted = self.shards.hosted.get(agent_id)
                if hosted is None:
                    raise MessageError("unknown-agent", f"act from {agent_id}, not a member")
                self._act_agent[event[1]] = agent_id
                # its arrays are the reader's: the clock takes it into the world's at once
                act = hosted.reader.read(event[2])
            except MessageError as err:
                self.drops.add(err)
                return
            self.shards.carry_out(self.clock.act(agent_id, act, now))
        elif kind == "alive":
            try:
                agent_id, robots = self.keys.parse_agent_alive(event[2])
            except MessageError as err:
                self.drops.add(err)
                return
            if not event[1]:
                self.shards.carry_out(self.clock.handle(Left(agent_id), now))
            elif self.grants is not None and not self.grants.covers(agent_id, robots):
                # the router's access list should have refused this token: never join it
                granted = list(self.grants.agents.get(agent_id, ()))
                detail = f"{agent_id} claims robots {list(robots)}; its grants cover {granted}"
                self.drops.add(MessageError("robot-not-granted", detail))
            else:
                self.shards.carry_out(self.clock.handle(Joined(agent_id, robots), now))
        elif kind == "observer":  # a token came (give that observer every trace it lacks) or went
            if not event[1]:
                self.outbox.observer_went()
                return
            again = self.outbox.observer_came()
            for robot_id, _, payload in again:
                self._trace_pub(robot_id).put(payload)
            if again:
                log.info("re-sent %d unacknowledged traces to a new observer", len(again))
        elif kind == "progress":
            try:
                progress = codec.decode(event[1], "progress")
            except MessageError as err:
                self.drops.add(err)
                return
            assert isinstance(progress, ObserverProgress)
            self.outbox.acknowledge(progress.rows)

    def _declare_sense(self, agent_id: str) -> None:
        self._sense_pubs[agent_id] = self.session.declare_publisher(
            self.keys.sense(agent_id), congestion_control=zenoh.CongestionControl.BLOCK
        )

    def _undeclare_sense(self, agent_id: str) -> None:
        self._sense_pubs.pop(agent_id).undeclare()
        self._act_agent = {k: a for k, a in self._act_agent.items() if a != agent_id}

    def _publish_sense(self, agent_id: str, payload: bytes | bytearray) -> None:
        self._sense_pubs[agent_id].put(payload)

    def _ticked(self, tick: int) -> None:
        now = time.perf_counter()
        self._tick_s.append(now - self._tick_started)
        self._tick_started = now
        if self.snapshot_every and tick % self.snapshot_every == 0:
            self._publish_snapshot(tick)

    # -- what the observer gets -----------------------------------------------------------------
    def _publish_trace(self, e: Ended) -> None:
        t = e.trace
        recorded = self.sms_every and e.evaluation % self.sms_every == 0
        msg = TraceMessage(
            e.robot_id, e.evaluation, e.tick, t.fine_cells, t.fine_steps, t.end_xy,
            t.end_heading_rad, t.goal_distance_units, t.goal_reached, t.path_units,
            t.path_xy if recorded else None,
        )  # fmt: skip
        payload = codec.encode(msg)
        self._trace_pub(e.robot_id).put(payload)
        if not self.outbox.add(e.robot_id, e.evaluation, payload, time.monotonic()):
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
        ids, xy, heading, readings = self.shards.poses()
        if ids:
            snapshot = WorldSnapshot(tick, ids, xy, heading, readings)
            self._snapshot_pub.put(codec.encode(snapshot))

    def _each_second(self, now: float) -> None:
        """The status, and again the traces the observer has long left unconfirmed (`serve`
        calls it once a second)."""
        overdue = self.outbox.overdue(now)
        for robot_id, _, payload in overdue:
            self._trace_pub(robot_id).put(payload)
        if overdue:
            log.info("re-sent %d traces the observer has not confirmed", len(overdue))
        self._publish_status(now)

    def _publish_status(self, now: float) -> None:
        tick = self.clock.tick
        rate = (tick - self._ticks_at_status) / max(now - self._status_time, 1e-9)
        self._ticks_at_status, self._status_time = tick, now
        durations = np.array(self._tick_s) * 1e3 if self._tick_s else np.zeros(1)
        self._tick_s.clear()
        p50, p99 = np.percentile(durations, [50, 99])
        status = WorldStatus(
            tick,
            tuple(sorted(self.clock.robots)),
            tuple(self.clock.agent_ids),
            float(rate),
            self.clock_name,
            dict(self.drops.counts),
            float(p50),
            float(p99),
            self.epoch,
        )
        self._status_pub.put(codec.encode(status))

    def close(self) -> None:
        self._publish_status(time.monotonic())
        self._save_kept()

    # -- the unconfirmed traces, kept across a stop ---------------------------------------------
    # Stopped together with the observer (Ctrl-C), the world would take the traces it keeps for
    # the observer with it, while each agent's checkpoint keeps its report: a trace sent but not
    # yet received would be lost for good (the observer keeps those it received, in its
    # held-traces.bin). The next world of the run gives them again, as to any observer that
    # comes; the observer's progress then confirms or discards them like any other.
    def _load_kept(self, now: float) -> None:
        if self.keep_dir is None:
            return
        path = self.keep_dir / KEPT_TRACES
        try:
            kept = read_traces(path, "bad-kept-traces")
        except MessageError as err:  # a torn or foreign file: the run goes on without it
            self.drops.add(err)
            return
        for robot_id, trace, payload in kept:
            self.outbox.add(robot_id, trace.evaluation, payload, now)
        if kept:
            log.info("%d traces the observer had not confirmed, from %s", len(kept), path)

    def _save_kept(self) -> None:
        if self.keep_dir is None:
            return
        path = self.keep_dir / KEPT_TRACES
        kept = [(robot_id, bytes(payload)) for robot_id, _, payload in self.outbox.pending]
        write_traces(path, kept)
        if kept:
            log.info("%d traces the observer has not confirmed: kept in %s", len(kept), path)


def main(argv: list[str] | None = None) -> int:
    p = znode.node_parser("python -m world_server", __doc__, role="router")
    p.add_argument("--config", type=Path, default=None, help="the run's config.toml")
    p.add_argument("--arena", default=None, help="override [world] arena")
    p.add_argument("--mode", choices=("isolated", "shared"), default=None)
    p.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default=None,
        help="default: the config's [swarm] clock, else lockstep",
    )
    p.add_argument("--rate", type=float, default=50.0, help="realtime ticks per second")
    p.add_argument("--act-timeout", type=float, default=1.0, help="lockstep wait, seconds")
    p.add_argument(
        "--send-position",
        action="store_true",
        help="send each robot its position (the novelty fitness needs it; default: the "
        "config's [swarm] send_position)",
    )
    p.add_argument("--snapshot-every", type=int, default=10, help="ticks between snapshots")
    p.add_argument(
        "--keep-dir",
        type=Path,
        default=None,
        help="the run directory: traces the observer has not confirmed at a stop are kept "
        f"there ({KEPT_TRACES}) and given again by the next world of the run",
    )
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
        tables = load_toml(args.config) if args.config else {}
        # the goal radius is a [metrics] number (the observer's table, validated by the
        # launcher); the world needs it to say whether a trace reached the goal
        goal_radius = float(tables.get("metrics", {}).get("goal_radius_units", 20.0))
        swarm = tables.get("swarm", {})
        clock = args.clock or swarm.get("clock", "lockstep")
        if clock not in ("lockstep", "realtime"):
            raise ConfigError(f"{args.config} [swarm] clock: {clock!r} is not lockstep/realtime")
        send_position = args.send_position or bool(swarm.get("send_position", False))
        record_sms_every = sms_every(tables)
        # what the world serves to the other nodes: its file, with the command line's
        # overrides (a file given as is to another node then agrees with it)
        tables = {**tables, "world": {**tables.get("world", {})}, "swarm": {**swarm}}
        for key in ("arena", "mode"):
            if getattr(args, key):
                tables["world"][key] = getattr(args, key)
        if args.clock:
            tables["swarm"]["clock"] = clock
        if args.send_position:
            tables["swarm"]["send_position"] = True
        tables = {name: table for name, table in tables.items() if table}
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
            clock=clock,
            rate_hz=args.rate,
            act_timeout_s=args.act_timeout,
            send_position=send_position,
            snapshot_every=args.snapshot_every,
            goal_radius_units=goal_radius,
            start_robots=args.start_robots,
            start_timeout_s=args.start_timeout,
            own_shard_robots=args.own_shard_robots,
            grants=grants,
            sms_every=record_sms_every,
            keep_dir=args.keep_dir,
        )

        def stop() -> None:
            node.stopping = True

        znode.on_stop(stop)
        config_queryable = znode.serve_config(session, keys, tables)
        log.info("serving the run's config %s on %s", config_hash(tables)[:12], keys.world_config)
        print(f"READY world {world.arena.name} {world.mode} {clock}", flush=True)
        node.serve()
        config_queryable.undeclare()
        return 0
    finally:
        if node is not None:
            node.close()
        session.close()
