"""The observer: subscribes to a run and writes its results and its Rerun recording.

It pairs each evaluation's `EvalReport` (from the agent) with its `TraceMessage` (from the
world), writes one row per robot and evaluation to ``evaluations.csv`` (duplicates from a
restarted agent are ignored), logs poses, heat maps and series to ``recording.rrd``, and when
every expected robot has completed its evaluations (or on SIGINT / SIGTERM) writes
``summary.json``: patrolling p(l) and goal metrics over the robots, as over the runs of the
in-process experiment. A restarted observer continues the same files and records into
``recording-2.rrd`` (Rerun opens both together).
"""

from __future__ import annotations

import json
import logging
import math
import queue
import signal
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from observer.metrics import (
    SELECTIONS,
    MetricsConfig,
    goal_stats,
    mean_std,
    patrolling,
    select,
    visit_counts,
)
from observer.recorder import Recorder
from observer.results import SwarmResults, evaluation_row
from swarm_protocol import codec
from swarm_protocol import node as znode
from swarm_protocol.config import RunConfig, load_sections
from swarm_protocol.errors import MessageError, SwarmError
from swarm_protocol.files import EXIT_WRITE_FAILED
from swarm_protocol.keys import Keys
from swarm_protocol.messages import EvalReport, ObserverProgress, TraceMessage
from world_server.arena import load_arena
from world_server.trace import FINE_CELL_UNITS, coarsen
from world_server.world import WorldConfig

log = logging.getLogger("observer")


class ObserverNode:
    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        out: Path,
        arena_name: str,
        metrics: MetricsConfig,
        *,
        robots: int,
        evaluations: int,
        pose_every: int = 10,
    ) -> None:
        self.keys, self.out = keys, Path(out)
        self.arena = load_arena(arena_name)
        self.metrics = metrics
        self.expected = robots * evaluations
        self.robots, self.evaluations = robots, evaluations
        self.fine = self.arena.grid(FINE_CELL_UNITS)
        self.grid = self.arena.grid(metrics.cell_sides[0])
        self.results = SwarmResults(self.out)
        n = 1
        path = self.out / "recording.rrd"
        while path.exists():
            n += 1
            path = self.out / f"recording-{n}.rrd"
        self.recorder = Recorder(path, self.arena, self.grid, pose_every=pose_every)
        # a restarted observer: its new recording starts with the series and the heat map of
        # every row already written, so the newest file alone tells the whole story so far
        for row in self.results.rows():
            self.recorder.log_evaluation(
                robot_id=int(row["robot_id"]),
                evaluation=int(row["evaluation"]),
                tick=int(row["tick"]),
                fitness=float(row["fitness"]),
                sigma=float(row["sigma"]),
                sms_count=int(row["sms_count"]),
                restarts=int(row["restarts"]),
            )
        # per robot, n such that its evaluations 0..n-1 are all written (what agents and
        # world are told each second), advanced as rows are written
        self._prefix: dict[int, int] = {}
        for rid in sorted({r for r, _ in self.results.written}):
            self._advance_prefix(rid)
            for cells in self.results.visits(rid):
                self.recorder.add_visits(coarsen(cells, self.fine, self.grid))
        self._heat_dirty = bool(self.results.written)
        self.reports: dict[tuple[int, int], EvalReport] = {}
        self.traces: dict[tuple[int, int], TraceMessage] = {}
        self.drops: dict[str, int] = {}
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

    def _drop(self, err: MessageError) -> None:
        if err.kind not in self.drops:
            log.warning("dropping a bad message (%s): %s", err.kind, err.detail)
        self.drops[err.kind] = self.drops.get(err.kind, 0) + 1

    @property
    def complete(self) -> bool:
        return len(self.results.written) >= self.expected

    def _publish_progress(self) -> None:
        self._progress_pub.put(codec.encode(ObserverProgress(dict(self._prefix))))

    def _advance_prefix(self, rid: int) -> None:
        n = self._prefix.get(rid, 0)
        while (rid, n) in self.results.written:
            n += 1
        self._prefix[rid] = n

    def serve(self) -> None:
        flushed = progressed = time.monotonic()
        while not self.stopping and not self.complete:
            if time.monotonic() - progressed > 1.0:
                self._publish_progress()
                progressed = time.monotonic()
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

    def _handle(self, kind: str, key: str, payload: bytes) -> None:
        try:
            if kind == "eval":
                rid = self.keys.robot_of(key, "eval")
                rep = codec.decode(payload, "eval", robot_id=rid)
                self.reports[(rid, rep.evaluation)] = rep
                self._pair(rid, rep.evaluation)
            elif kind == "trace":
                rid = self.keys.robot_of(key, "trace")
                tr = codec.decode(payload, "trace", robot_id=rid)
                self.traces[(rid, tr.evaluation)] = tr  # a redone evaluation replaces it
                self._pair(rid, tr.evaluation)
            elif kind == "snapshot":
                snap = codec.decode(payload, "snapshot")
                self._last_tick = snap.tick
                self.recorder.log_poses(snap.tick, snap.robot_ids, snap.xy, snap.heading_rad)
            elif kind == "status":
                self.world_drops = dict(codec.decode(payload, "status").drops)
        except MessageError as err:
            self._drop(err)

    def _pair(self, rid: int, evaluation: int) -> None:
        key = (rid, evaluation)
        if key not in self.reports or key not in self.traces:
            return
        rep, tr = self.reports.pop(key), self.traces.pop(key)
        if key in self.results.written:
            self.duplicates += 1
            return
        cells_metric = coarsen(tr.fine_cells, self.fine, self.grid)
        row = {
            "robot_id": rid,
            **evaluation_row(rep, tr, cells_visited=len(cells_metric), tick=tr.tick),
        }
        self.results.append(row, tr.fine_cells)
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
        rows = self.results.rows()
        by_robot: dict[int, list[dict]] = {}
        for r in rows:
            by_robot.setdefault(int(r["robot_id"]), []).append(r)
        patrol: dict = {}
        arena = self.arena
        for side in self.metrics.cell_sides:
            grid = arena.grid(side)
            per = {sel: {lv: [] for lv in self.metrics.levels} for sel in SELECTIONS}
            for rid, rrows in sorted(by_robot.items()):
                order = np.argsort([int(r["evaluation"]) for r in rrows])
                fitness = np.array([float(rrows[i]["fitness"]) for i in order])
                visits = self.results.visits(rid)
                cells = [coarsen(v, self.fine, grid) for v in visits[: len(fitness)]]
                for sel in SELECTIONS:
                    idx = select(fitness[: len(cells)], sel, self.metrics.best_count)
                    counts = visit_counts([cells[i] for i in idx], grid)
                    for lv, p in patrolling(counts, grid, self.metrics.levels).items():
                        per[sel][lv].append(p)
            patrol[f"{side:g}"] = {
                sel: {str(lv): _mean_std_dict(v) for lv, v in per[sel].items() if v}
                for sel in SELECTIONS
            }
        goals = {}
        for rid, rrows in sorted(by_robot.items()):
            reached = np.array(
                [
                    r["goal_reached"] == "1"
                    for r in sorted(rrows, key=lambda r: int(r["evaluation"]))
                ]
            )
            g = goal_stats(reached)
            goals[str(rid)] = {"fraction": g.fraction, "first_evaluation": g.first_evaluation}
        fractions = [g["fraction"] for g in goals.values()]
        return {
            "complete": self.complete,
            "robots_expected": self.robots,
            "evaluations_per_robot": self.evaluations,
            "rows": len(rows),
            "robots_seen": sorted(by_robot),
            "patrolling_percent": patrol,
            "goal": {
                "per_robot": goals,
                "mean_fraction": float(np.mean(fractions)) if fractions else math.nan,
            },
            "drops": {"observer": self.drops, "world": self.world_drops},
            "duplicates_ignored": self.duplicates,
        }

    def close(self) -> None:
        self._publish_progress()  # the finished agents waiting on it may leave
        self._flush_heat()
        with open(self.out / "summary.json", "w") as fh:
            json.dump(self.summary(), fh, indent=2, allow_nan=True)
        self.recorder.close()
        self.results.close()


def _mean_std_dict(values: list[float]) -> dict[str, float]:
    m, s = mean_std(values)
    return {"mean": m, "std": s}


def main(argv: list[str] | None = None) -> int:
    p = znode.node_parser("python -m observer", __doc__, role="client")
    p.add_argument("--out", type=Path, required=True, help="the run directory")
    p.add_argument("--config", type=Path, default=None, help="the run's config.toml")
    p.add_argument("--robots", type=int, required=True, help="robots expected")
    p.add_argument("--pose-every", type=int, default=10, help="ticks between logged poses")
    args = p.parse_args(argv)
    znode.setup_logging(args.log_level, "observer")
    try:
        parts = load_sections(
            args.config, {"run": RunConfig, "metrics": MetricsConfig, "world": WorldConfig}
        )
        run, metrics, arena = parts["run"], parts["metrics"], parts["world"].arena
        args.out.mkdir(parents=True, exist_ok=True)
        session = znode.open_session(znode.options_from_args(args, role="client"))
    except (SwarmError, ValueError, OSError, ConnectionError) as exc:
        print(f"observer: {exc}", file=sys.stderr)
        return 2
    node = None
    try:
        node = ObserverNode(
            session,
            Keys(args.run_id),
            args.out,
            arena,
            metrics,
            robots=args.robots,
            evaluations=run.evaluations,
            pose_every=args.pose_every,
        )

        def stop(signum: int, frame: object) -> None:
            node.stopping = True

        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)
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
