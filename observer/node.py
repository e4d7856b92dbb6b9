"""The observer: subscribes to a run and writes its results and its Rerun recording.

It pairs each evaluation's `EvalReport` (from the agent) with its `TraceMessage` (from the
world), writes one row per evaluation to the robot's run directory,
``<arena>/<fitness>/run-<NN>/evaluations.csv`` with its visits, the layout of an in-process
experiment (duplicates from a restarted agent are ignored), logs poses, heat maps and series
to ``recording.rrd``, and when every expected robot has completed its evaluations (or on
SIGINT / SIGTERM) writes the run's summary with the in-process experiment's own function
(`observer.summary`: ``summary.csv``, ``per_run.csv``, the combined ``evaluations.csv``)
and ``summary.json`` (patrolling p(l) and goal metrics over the robots, dropped messages).
A restarted observer continues the same files and records into ``recording-2.rrd`` (Rerun
opens both together).
"""

from __future__ import annotations

import json
import logging
import math
import queue
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from observer.metrics import MetricsConfig, goal_stats
from observer.recorder import Recorder, next_recording
from observer.results import Pairs, RunTable, evaluation_row
from observer.summary import Job, discover_jobs, write_summary
from swarm_protocol import codec
from swarm_protocol import node as znode
from swarm_protocol.config import RunConfig, load_toml, sections
from swarm_protocol.drops import Drops
from swarm_protocol.errors import MessageError, SwarmError
from swarm_protocol.files import EXIT_WRITE_FAILED, allow_open_files, arena_label
from swarm_protocol.kept import read_traces, write_traces
from swarm_protocol.keys import Keys
from swarm_protocol.messages import (
    EvalReport,
    ObserverProgress,
    SmsTrace,
    TraceMessage,
    WorldStatus,
)
from swarm_protocol.robot import RobotConfig
from swarm_protocol.served import setting
from world_server.arena import load_arena
from world_server.config import WorldConfig
from world_server.sensors import SensorConfig
from world_server.trace import FINE_CELL_UNITS, coarsen

log = logging.getLogger("observer")
# the run directory's file of the world traces still waiting for their reports at a stop
HELD_TRACES = "held-traces.bin"


class ObserverNode:
    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        out: Path,
        arena: str,
        fitness: str,
        metrics: MetricsConfig,
        *,
        robots: int,
        evaluations: int,
        pose_every: int = 10,
        stall_warn_s: float = 60.0,
        robot: RobotConfig | None = None,
        sensors: SensorConfig | None = None,
        viewer_url: str | None = None,
    ) -> None:
        self.keys, self.out = keys, Path(out)
        self.stall_warn_s = stall_warn_s
        self._last_row_at = self._stall_warned_at = time.monotonic()
        self.arena_spec, self.fitness = arena, fitness
        self.arena = load_arena(arena)
        self.metrics = metrics
        self.expected = robots * evaluations
        self.robots, self.evaluations = robots, evaluations
        self.fine = self.arena.grid(FINE_CELL_UNITS)
        self.grid = self.arena.grid(metrics.cell_sides[0])
        path = next_recording(self.out)
        self.recorder = Recorder(
            path, self.arena, self.grid, robot=robot, sensors=sensors, pose_every=pose_every,
            viewer_url=viewer_url,
        )  # fmt: skip
        began = "resumed" if path.name != "recording.rrd" else "started"
        self.recorder.log_event(
            f"observer {began}: {robots} robots x {evaluations} evaluations, {fitness}, "
            f"{self.arena.name}",
            tick=0,
        )
        # a recorded evaluation's path (from the world's trace) and sms (from the agent) meet
        # here, whichever comes first
        self._paths: dict[tuple[int, int], tuple[np.ndarray, int]] = {}
        self._sms: dict[tuple[int, int], SmsTrace] = {}
        self._agents: tuple[str, ...] = ()
        self._robots_seen: tuple[int, ...] = ()
        self._drops_seen: dict[str, dict[str, int]] = {}  # world's, observer's: as logged
        self._world_epoch: int | None = None
        self.tables: dict[int, RunTable] = {}
        self.written: set[tuple[int, int]] = set()
        # per robot, n such that its evaluations 0..n-1 are all written (what agents and
        # world are told each second)
        self._prefix: dict[int, int] = {}
        # a restarted observer: its new recording starts with the series and the heat map of
        # every row already written, so the newest file alone tells the whole story so far
        label = arena_label(arena)
        for job in discover_jobs(self.out):
            if (job.arena, job.fitness) == (label, fitness):
                self._resume(job.run)
        self._heat_dirty = bool(self.written)
        self.pairs = Pairs()
        self.drops = Drops(log)
        self._load_held()
        self.duplicates = 0
        self.world_drops: dict[str, int] = {}
        self.stopping = False
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        enqueue = self.events.put
        self._subs = [
            session.declare_subscriber(
                keys.all_evals, lambda s: enqueue(("eval", str(s.key_expr), s.payload.to_bytes()))
            ),
            session.declare_subscriber(
                keys.all_traces, lambda s: enqueue(("trace", str(s.key_expr), s.payload.to_bytes()))
            ),
            session.declare_subscriber(
                keys.all_clusters,
                lambda s: enqueue(("clusters", str(s.key_expr), s.payload.to_bytes())),
            ),
            session.declare_subscriber(
                keys.snapshot, lambda s: enqueue(("snapshot", "", s.payload.to_bytes()))
            ),
            session.declare_subscriber(
                keys.status, lambda s: enqueue(("status", "", s.payload.to_bytes()))
            ),
        ]
        self._last_tick = 0
        self._progress_pub = session.declare_publisher(keys.observer_progress)
        # announced after the subscribers exist: world and agents answer it by re-sending
        # recent traces and reports, so nothing ends while we are away is lost
        self._token = session.liveliness().declare_token(keys.observer_alive)

    def _table(self, robot_id: int) -> RunTable:
        table = self.tables.get(robot_id)
        if table is None:
            table = self.tables[robot_id] = RunTable(self._job(robot_id).directory(self.out))
            table.open()
        return table

    def _job(self, robot_id: int) -> Job:
        return Job(arena_label(self.arena_spec), self.fitness, robot_id)

    def _resume(self, robot_id: int) -> None:
        table = self._table(robot_id)
        data = table.read_table()
        evaluations = data["evaluation"].astype(np.int64)
        self.written.update((robot_id, int(e)) for e in evaluations)
        if len(evaluations):  # as columns: one call a series, however many rows
            values = {k: data[k] for k in ("fitness", "sigma", "restarts")}
            if (data["sms_count"] >= 0).all():
                values["sms_count"] = data["sms_count"]
            self.recorder.log_series(robot_id, evaluations, data["tick"], values)
        for cells in table.read_visits():
            self.recorder.add_visits(coarsen(cells, self.fine, self.grid))
        self._advance_prefix(robot_id)

    @property
    def complete(self) -> bool:
        return len(self.written) >= self.expected

    def _publish_progress(self) -> None:
        self._progress_pub.put(codec.encode(ObserverProgress(dict(self._prefix))))

    def _advance_prefix(self, rid: int) -> None:
        n = self._prefix.get(rid, 0)
        while (rid, n) in self.written:
            n += 1
        self._prefix[rid] = n

    def serve(self) -> None:
        flushed = progressed = time.monotonic()
        while not self.stopping and not self.complete:
            if time.monotonic() - progressed > 1.0:
                self._publish_progress()
                progressed = time.monotonic()
                self._warn_if_stalled(progressed)
            try:
                kind, key, payload = self.events.get(timeout=0.5)
            except queue.Empty:
                self._flush_heat()
                continue
            self._handle(kind, key, payload)
            if self.events.empty():
                self._flush_heat()
            if time.monotonic() - flushed > 2.0:  # what a kill -9 can lose: 2 s of recording
                self.recorder.flush()
                flushed = time.monotonic()

    def waiting_for(self) -> dict[int, str]:
        """The robots with evaluations still to write -> what each last reported."""
        waiting = {}
        for rid in range(self.robots):
            done = self._prefix.get(rid, 0)
            if done >= self.evaluations:
                continue
            pending = self.pairs.pending(rid)
            if done == 0 and not pending:
                said = "nothing yet"
            else:
                said = f"evaluations 0-{done - 1} written" if done else "none written"
                if pending:
                    said += f" ({pending})"
            waiting[rid] = said
        return waiting

    def _warn_if_stalled(self, now: float) -> None:
        """No row for `stall_warn_s`: say so, once per such period, naming who is awaited."""
        if self.stall_warn_s <= 0:
            return
        quiet = now - self._last_row_at
        if quiet < self.stall_warn_s or now - self._stall_warned_at < self.stall_warn_s:
            return
        self._stall_warned_at = now
        waiting = self.waiting_for()
        shown = "; ".join(f"robot {r}: {said}" for r, said in list(waiting.items())[:8])
        more = f"; and {len(waiting) - 8} more" if len(waiting) > 8 else ""
        log.warning(
            "no evaluation row for %.0f s (%d of %d written): waiting for %d robots: %s%s",
            quiet,
            len(self.written),
            self.expected,
            len(waiting),
            shown,
            more,
        )

    def _handle(self, kind: str, key: str, payload: bytes) -> None:
        try:
            if kind == "eval":
                rid = self.keys.robot_of(key, "eval")
                rep = codec.decode(payload, "eval", robot_id=rid)
                self._write(self.pairs.report(rep))
            elif kind == "trace":
                rid = self.keys.robot_of(key, "trace")
                self._trace(rid, codec.decode(payload, "trace", robot_id=rid))
            elif kind == "clusters":
                rid = self.keys.robot_of(key, "clusters")
                sms = codec.decode(payload, "clusters", robot_id=rid)
                self._keep(self._sms, (rid, sms.evaluation), sms)
            elif kind == "snapshot":
                snap = codec.decode(payload, "snapshot")
                self._last_tick = snap.tick
                self.recorder.log_poses(
                    snap.tick, snap.robot_ids, snap.xy, snap.heading_rad, snap.readings
                )
            elif kind == "status":
                self._status(codec.decode(payload, "status"))
        except MessageError as err:
            self.drops.add(err)  # in the recording's events with the next status (each second)

    def _trace(self, rid: int, tr: TraceMessage) -> None:
        if tr.path_xy is not None:
            self._keep(self._paths, (rid, tr.evaluation), (tr.path_xy, tr.tick))
        self._write(self.pairs.trace(rid, tr.evaluation, tr))

    # -- the traces held at a stop ----------------------------------------------------------
    # A world trace comes before its agent's report (the world ends an evaluation before the
    # agent hears of it). Stopped together (Ctrl-C), the world takes the traces it still
    # keeps for us with it, while the agent's checkpoint keeps its report and gives it again
    # after the rerun: a trace held here at the stop would be lost for good. So `close`
    # writes the traces still waiting for their reports to the run directory, and a resumed
    # observer takes them back.
    def _load_held(self) -> None:
        path = self.out / HELD_TRACES
        try:
            held = read_traces(path, "bad-held-traces")
        except MessageError as err:  # a torn or foreign file: what it held is lost, the run goes on
            self.drops.add(err)
            return
        taken = [(rid, tr) for rid, tr, _ in held if (rid, tr.evaluation) not in self.written]
        for rid, tr in taken:
            self._trace(rid, tr)
        if held:
            log.info("took back %d traces held at the last stop (%s)", len(taken), path)

    def _save_held(self) -> None:
        path = self.out / HELD_TRACES
        held = self.pairs.held_traces()
        write_traces(path, [(rid, codec.encode(tr)) for rid, _, tr in held])
        if held:
            log.info(
                "%d traces wait for their reports: kept in %s for the next run", len(held), path
            )

    def _keep(self, store: dict, key: tuple[int, int], value: object) -> None:
        """Hold a recorded evaluation's path or sms until the other arrives; then log both."""
        store[key] = value
        if key in self._paths and key in self._sms:
            (path_xy, tick), sms = self._paths.pop(key), self._sms.pop(key)
            self.recorder.log_sms(
                robot_id=key[0], evaluation=key[1], tick=tick, path_xy=path_xy,
                clusters=sms.clusters, centroids=sms.centroids, counts=sms.counts,
                inherited=sms.inherited,
            )  # fmt: skip
        for held in (self._paths, self._sms):  # a half whose other half never comes
            while len(held) > 4 * max(self.robots, 16):
                held.pop(next(iter(held)))

    def _status(self, status: WorldStatus) -> None:
        """The world's status: its drop counters, and the run's events (agents joining or
        leaving, dropped messages) for the recording's log."""
        self.world_drops = dict(status.drops)
        tick = status.tick
        if self._world_epoch is not None and status.epoch != self._world_epoch:
            self.recorder.log_event(
                f"the world restarted (its clock at {tick})", tick=tick, level="WARN"
            )
            self._drops_seen.pop("world", None)  # the new world counts from zero
        self._world_epoch = status.epoch
        for agent in sorted(set(status.agents) - set(self._agents)):
            self.recorder.log_event(f"{agent} joined", tick=tick)
        for agent in sorted(set(self._agents) - set(status.agents)):
            self.recorder.log_event(f"{agent} left", tick=tick, level="WARN")
        self._agents = status.agents
        robots = set(status.robot_ids)
        if robots != set(self._robots_seen):
            self.recorder.log_event(
                f"{len(robots)} robots in the arena: {sorted(robots)[:16]}"
                + (" ..." if len(robots) > 16 else ""),
                tick=tick,
            )
            self._robots_seen = status.robot_ids
        for who, counts in (("world", status.drops), ("observer", self.drops.counts)):
            seen = self._drops_seen.setdefault(who, {})
            for kind, count in sorted(counts.items()):
                if count > seen.get(kind, 0):
                    self.recorder.log_event(
                        f"{who} dropped {count - seen.get(kind, 0)} message(s): {kind} "
                        f"({count} in all)",
                        tick=tick,
                        level="WARN",
                    )
            self._drops_seen[who] = dict(counts)

    def _write(self, met: tuple[EvalReport, TraceMessage] | None) -> None:
        if met is None:
            return
        rep, tr = met
        rid, evaluation = rep.robot_id, rep.evaluation
        if (rid, evaluation) in self.written:
            self.duplicates += 1
            return
        cells_metric = coarsen(tr.fine_cells, self.fine, self.grid)
        # the world's clock after the evaluation's last step: its age in an uninterrupted run
        row = evaluation_row(rep, tr, cells_visited=len(cells_metric), tick=tr.tick + 1)
        self._table(rid).append(row, tr.fine_cells, tr.fine_steps)
        self.written.add((rid, evaluation))
        self._last_row_at = time.monotonic()
        self._advance_prefix(rid)
        self.recorder.log_evaluation(
            robot_id=rid,
            evaluation=evaluation,
            tick=tr.tick,
            fitness=rep.fitness,
            sigma=rep.sigma,
            sms_count=rep.sms_count,
            restarts=rep.restarts,
        )
        self.recorder.add_visits(cells_metric)
        self._heat_dirty = True
        self._last_tick = max(self._last_tick, tr.tick)

    def _flush_heat(self) -> None:
        if self._heat_dirty:
            self.recorder.log_heatmap(self._last_tick)
            self._heat_dirty = False

    def summary(self) -> dict:
        """summary.json: the patrolling rows of summary.csv by cell side, selection and level,
        the goal per robot, the drops."""
        for table in self.tables.values():
            table.close()  # flushed: the summary reads the files
        label = arena_label(self.arena_spec)
        _, rows = write_summary(self.out, self.metrics, {label: self.arena_spec})
        patrol: dict = {}
        for r in rows:
            if (r["arena"], r["fitness"]) != (label, self.fitness):
                continue
            by_sel = patrol.setdefault(f"{r['cell']:g}", {}).setdefault(r["selection"], {})
            by_sel[str(r["l"])] = {"mean": r["mean"], "std": r["std"]}
        goals = {}
        for rid in sorted(self.tables):
            reached = self.tables[rid].read_table()["goal_reached"] > 0
            g = goal_stats(reached)
            goals[str(rid)] = {"fraction": g.fraction, "first_evaluation": g.first_evaluation}
        fractions = [g["fraction"] for g in goals.values()]
        return {
            "complete": self.complete,
            "robots_expected": self.robots,
            "evaluations_per_robot": self.evaluations,
            "rows": len(self.written),
            "robots_seen": sorted(self.tables),
            "patrolling_percent": patrol,
            "goal": {
                "per_robot": goals,
                "mean_fraction": float(np.mean(fractions)) if fractions else math.nan,
            },
            "drops": {"observer": self.drops.counts, "world": self.world_drops},
            "duplicates_ignored": self.duplicates,
        }

    def close(self) -> None:
        while True:  # what came before the stop, a trace among it, is not lost with the queue
            try:
                self._handle(*self.events.get_nowait())
            except queue.Empty:
                break
        self._save_held()
        self._publish_progress()  # the finished agents waiting on it may leave
        self._flush_heat()
        done = "complete" if self.complete else "stopped"
        self.recorder.log_event(
            f"run {done}: {len(self.written)} of {self.expected} evaluations written",
            tick=self._last_tick,
        )
        summary = self.summary()
        with open(self.out / "summary.json", "w") as fh:
            json.dump(summary, fh, indent=2, allow_nan=True)
        self.recorder.close()


def main(argv: list[str] | None = None) -> int:
    p = znode.node_parser("python -m observer", __doc__, role="client")
    p.add_argument("--out", type=Path, required=True, help="the run directory")
    p.add_argument("--robots", type=int, required=True, help="robots expected")
    p.add_argument(
        "--fitness", default=None, help="the robots' fitness (default: the config's [swarm] one)"
    )
    p.add_argument("--pose-every", type=int, default=10, help="ticks between logged poses")
    p.add_argument(
        "--viewer-url",
        default=None,
        metavar="URL",
        help="also stream the recording to the Rerun viewer listening there "
        "(rerun+http://HOST:PORT/proxy); the file is written as well",
    )
    p.add_argument(
        "--stall-warn",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="warn when no evaluation row arrives for this long, naming the robots awaited "
        "(default 60; 0: never)",
    )
    args = p.parse_args(argv)
    znode.setup_logging(args.log_level, "observer")
    session = None
    try:
        # every robot's table stays open once its first row came: said before anything starts
        allow_open_files(args.robots, f"an observer of {args.robots} robots")
        mine = load_toml(args.config) if args.config else None
        args.out.mkdir(parents=True, exist_ok=True)
        session = znode.open_session(znode.options_from_args(args, role="client"))
        tables, where = znode.run_config(session, Keys(args.run_id), mine, args)
        parts = sections(
            tables,
            where,
            {
                "run": RunConfig,
                "metrics": MetricsConfig,
                "world": WorldConfig,
                "robot": RobotConfig,
            },
        )
        run, metrics, arena = parts["run"], parts["metrics"], parts["world"].arena
        fitness = setting(tables, "swarm", "fitness", args.fitness, option="--fitness")
    except (SwarmError, ValueError, OSError, ConnectionError) as exc:
        print(f"observer: {exc}", file=sys.stderr)
        if session is not None:
            session.close()
        return 2
    node = None
    try:
        node = ObserverNode(
            session,
            Keys(args.run_id),
            args.out,
            arena,
            fitness,
            metrics,
            robots=args.robots,
            stall_warn_s=args.stall_warn,
            evaluations=run.evaluations,
            pose_every=args.pose_every,
            robot=parts["robot"],
            sensors=parts["world"].sensors,
            viewer_url=args.viewer_url,
        )

        def stop() -> None:
            node.stopping = True

        znode.on_stop(stop)
        print("READY observer", flush=True)
        try:
            node.serve()
        except OSError as exc:
            log.error(
                "cannot write results (%s); stopping, the files written so far are complete rows",
                exc,
            )
            return EXIT_WRITE_FAILED
        return 0 if node.complete else 1
    finally:
        if node is not None:
            try:
                node.close()
            except Exception:  # any error (a file cut short by a full disk): the rows stand,
                log.exception("cannot write summary.json or close the recording")  # the status too
        session.close()
