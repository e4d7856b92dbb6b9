"""The Rerun recording of a run: the arena, the robots, what they sense, their series, events.

The only module that imports rerun (pinned to 0.41; its API changed across versions). It logs
through an explicit `RecordingStream` to a file (and, given a viewer's address, to that viewer
as well), with a default blueprint (`blueprint`), so ``rerun FILE.rrd`` opens ready. Tests read
recordings back with ``rerun.chunk.RrdReader``. Entities (timelines ``tick`` and, for what
happens at an evaluation's end, ``evaluation``):

==================================  ======================  ====================================
entity                              archetype               what
==================================  ======================  ====================================
``arena/walls``                     LineStrips2D (static)   the maze
``arena/goal``                      Points2D (static)       the goal, drawn at its radius
``arena/heatmap``                   Image (+ Transform3D)   visits of all evaluations so far
``arena/robots``                    Points2D                robots, class id = robot id
``arena/headings``                  Arrows2D                where each robot faces
``arena/trails``                    LineStrips2D            each robot's last positions
``arena/rays``                      LineStrips2D            8 rays a robot, rim to where they
                                                            stop, red (near) to green (clear)
``arena/sms/<robot>``               Points2D                a recorded evaluation's trajectory,
                                                            class id = the sms cluster of each
                                                            step (label: its visits)
``arena/best``                      Points2D                in-process: the best individual's
                                                            trajectory, coloured the same way
``fitness|sigma|sms_count|``        Scalars                 one line per robot, one view each
``restarts/<robot>``
``clusters/<robot>/new``,           BarChart                visits of the robot's states (new
``clusters/<robot>/inherited``                              ones, and those its table inherited)
``clusters/<robot>/centroids``      Tensor                  the states' centroids (p x 10)
``events``                          TextLog                 robots joined or left, drops, ...
==================================  ======================  ====================================

A robot has one colour everywhere (its point, trail, and line in every plot, named
``robot <id>``: the annotation context of ``arena/robots`` and the series' ``SeriesLines``); an
sms cluster has one colour in every trajectory of its robot (its index picks the hue).

Poses arrive decimated by the world (``--snapshot-every``) and are decimated again here
(``pose_every`` ticks), which keeps a long recording small (see `bench`).
"""

from __future__ import annotations

import colorsys
import logging
import time
import uuid
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from swarm_protocol.robot import RobotConfig
from world_server.arena import Arena, CellGrid
from world_server.sensors import RayLayout, SensorConfig

SERIES = ("fitness", "sigma", "sms_count", "restarts")
SERIES_TITLES = {
    "fitness": "Fitness",
    "sigma": "ES step size (sigma)",
    "sms_count": "Sensori-motor states",
    "restarts": "ES restarts",
}
ARENA_VIEW = "Arena"
EVENTS_VIEW = "Events"
STATES_VIEW = "States (visits)"
CENTROIDS_VIEW = "States (centroids)"
_GOLDEN = 0.618033988749895
log = logging.getLogger("observer.recorder")


def hue_color(index: int) -> tuple[int, int, int]:
    """A colour for an index, stable and well spread (golden-ratio steps of the hue)."""
    r, g, b = colorsys.hsv_to_rgb((index * _GOLDEN) % 1.0, 0.75, 0.9)
    return int(255 * r), int(255 * g), int(255 * b)


def _rgba(rgb: tuple[int, int, int]) -> int:
    """A colour as Rerun's packed 0xRRGGBBAA (converted 5x faster than a tuple)."""
    return (rgb[0] << 24) | (rgb[1] << 16) | (rgb[2] << 8) | 0xFF


_PALETTE = np.array([hue_color(i) for i in range(4096)], dtype=np.uint8)


def cluster_colors(clusters: np.ndarray) -> np.ndarray:
    """The colour of each cluster index (n, 3): `hue_color`, from a table."""
    return _PALETTE[np.asarray(clusters, dtype=np.int64) % len(_PALETTE)]


def blueprint() -> rrb.Blueprint:
    """The layout a recording opens with: the arena on the left, 3/5 of the width and the whole
    height; on the right one plot per series (one line per robot) and, in tabs, the events,
    the robots' states (visit counts) and their centroids. The heat map, rays, trails and sms
    trajectories are entities of the arena view: each can be hidden in the blueprint panel."""
    whole = rrb.TimeRange(
        start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )
    axis = rrb.TimeAxis(view_range=whole)
    series = [  # the whole run on a shared time axis, not a window around the cursor
        rrb.TimeSeriesView(
            name=SERIES_TITLES[s], origin=s, plot_legend=rrb.Corner2D.LeftTop, axis_x=axis
        )
        for s in SERIES
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name=ARENA_VIEW, origin="arena"),
            rrb.Vertical(
                *series,
                rrb.Tabs(
                    rrb.TextLogView(name=EVENTS_VIEW, origin="events"),
                    rrb.BarChartView(name=STATES_VIEW, origin="clusters"),
                    rrb.TensorView(name=CENTROIDS_VIEW, origin="clusters"),
                ),
                row_shares=[1, 1, 1, 1, 1.5],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def next_recording(directory: Path) -> Path:
    """Where a new recording of a run directory goes: ``recording.rrd``, or for a resumed run
    the first free ``recording-<n>.rrd`` (Rerun opens them together)."""
    path, n = Path(directory) / "recording.rrd", 1
    while path.exists():
        n += 1
        path = Path(directory) / f"recording-{n}.rrd"
    return path


class Recorder:
    def __init__(
        self,
        path: Path,
        arena: Arena,
        grid: CellGrid,
        *,
        robot: RobotConfig | None = None,
        sensors: SensorConfig | None = None,
        pose_every: int = 10,
        trail_length: int = 30,
        recording_id: str | None = None,
        viewer_url: str | None = None,
    ) -> None:
        """Record into `path`; with `viewer_url` (a viewer's ``rerun+http://HOST:PORT/proxy``)
        stream to that viewer too."""
        self.path = Path(path)
        self.viewer_url = viewer_url
        self.grid = grid
        self.pose_every = max(1, pose_every)
        self.trail_length = trail_length
        self.layout = RayLayout.build(
            (robot or RobotConfig()).radius_units, sensors or SensorConfig()
        )
        self.rec = rr.RecordingStream(
            "curiosity-swarm", recording_id=recording_id or str(uuid.uuid4())
        )
        if viewer_url:
            rr.set_sinks(
                rr.FileSink(str(self.path)),
                rr.GrpcSink(viewer_url),
                default_blueprint=blueprint(),
                recording=self.rec,
            )
        else:
            self.rec.save(str(self.path), default_blueprint=blueprint())
        rr.set_log_time_enabled(False, recording=self.rec)
        self._trails: dict[int, deque] = {}
        self._last_pose_tick: int | None = None
        self._robots_named: set[int] = set()
        self.heat = np.zeros(grid.n_cells, dtype=np.int64)
        walls = [[(w[0], w[1]), (w[2], w[3])] for w in arena.walls]
        self.rec.log(
            "arena/walls", rr.LineStrips2D(walls, radii=1.0, colors=[200, 200, 200]), static=True
        )
        self.rec.log(
            "arena/goal",
            rr.Points2D([arena.goal_xy], radii=20.0, colors=[[60, 200, 60, 80]]),
            static=True,
        )
        self.rec.log(
            "arena/heatmap",
            rr.Transform3D(
                translation=[grid.origin[0], grid.origin[1], 0.0],
                scale=[grid.side_units, grid.side_units, 1.0],
            ),
            static=True,
        )

    # -- robots --------------------------------------------------------------------------------
    def _name_robots(self, robot_ids: tuple[int, ...] | list[int]) -> None:
        """Give new robots their name and colour in the arena and in every series."""
        new = [int(r) for r in robot_ids if int(r) not in self._robots_named]
        if not new:
            return
        self._robots_named.update(new)
        classes = [
            rr.AnnotationInfo(id=r, label=f"robot {r}", color=_rgba(hue_color(r)))
            for r in sorted(self._robots_named)
        ]
        self.rec.log("arena/robots", rr.AnnotationContext(classes), static=True)
        for r in new:
            style = rr.SeriesLines(names=f"robot {r}", colors=hue_color(r), widths=1.5)
            for s in SERIES:
                self.rec.log(f"{s}/{r}", style, static=True)

    def log_poses(
        self,
        tick: int,
        robot_ids: tuple[int, ...],
        xy: np.ndarray,
        heading_rad: np.ndarray,
        readings: np.ndarray | None = None,
    ) -> bool:
        """Robots at `tick` (skipped unless pose_every ticks passed), with their rays when the
        readings (N, 8) are given; True if logged."""
        if self._last_pose_tick is not None and tick - self._last_pose_tick < self.pose_every:
            return False
        self._last_pose_tick = tick
        self._name_robots(robot_ids)
        self.rec.set_time("tick", sequence=int(tick))
        ids = np.asarray(robot_ids)
        self.rec.log(
            "arena/robots",
            rr.Points2D(xy, radii=8.0, class_ids=ids),  # named "robot <id>" by its class
        )
        vec = 12.0 * np.stack([np.cos(heading_rad), np.sin(heading_rad)], axis=1)
        self.rec.log("arena/headings", rr.Arrows2D(origins=xy, vectors=vec, colors=[240, 240, 240]))
        for r, p in zip(robot_ids, xy, strict=True):
            self._trails.setdefault(int(r), deque(maxlen=self.trail_length)).append(p.copy())
        trails = [(r, np.array(t)) for r, t in sorted(self._trails.items()) if len(t) > 1]
        if trails:
            self.rec.log(
                "arena/trails",
                rr.LineStrips2D(
                    [t for _, t in trails], radii=0.8, colors=[hue_color(r) for r, _ in trails]
                ),
            )
        if readings is not None:
            self.log_rays(xy, heading_rad, readings)
        return True

    def rays(self, xy: np.ndarray, heading_rad: np.ndarray, readings: np.ndarray) -> np.ndarray:
        """The rays as segments (N, 8, 2, 2): from where each leaves the rim to where it stops
        (``reading * range`` beyond the rim), in arena coordinates."""
        lay = self.layout
        reach = lay.rim_units[None, :] + np.clip(readings, 0.0, 1.0) * lay.range_units  # (N, 8)
        c, s = np.cos(heading_rad)[:, None], np.sin(heading_rad)[:, None]
        out = np.empty((len(xy), 8, 2, 2))
        for end, dist in ((0, lay.rim_units[None, :]), (1, reach)):
            px = lay.origin[:, 0] + dist * lay.direction[:, 0]  # robot frame
            py = lay.origin[:, 1] + dist * lay.direction[:, 1]
            out[:, :, end, 0] = xy[:, 0:1] + c * px - s * py
            out[:, :, end, 1] = xy[:, 1:2] + s * px + c * py
        return out

    def log_rays(self, xy: np.ndarray, heading_rad: np.ndarray, readings: np.ndarray) -> None:
        segments = self.rays(np.asarray(xy, float), np.asarray(heading_rad, float), readings)
        near = 1.0 - np.clip(np.asarray(readings, float), 0.0, 1.0).reshape(-1, 1)
        red, clear = np.array([230.0, 50.0, 40.0]), np.array([120.0, 190.0, 120.0])
        colors = (near * red + (1.0 - near) * clear).astype(np.uint8)
        self.rec.log(
            "arena/rays", rr.LineStrips2D(segments.reshape(-1, 2, 2), radii=0.4, colors=colors)
        )

    # -- evaluation ends -----------------------------------------------------------------------
    def log_evaluation(
        self,
        *,
        robot_id: int,
        evaluation: int,
        tick: int,
        fitness: float,
        sigma: float,
        sms_count: int,
        restarts: int,
    ) -> None:
        self._name_robots([robot_id])
        self.rec.set_time("evaluation", sequence=int(evaluation))
        self.rec.set_time("tick", sequence=int(tick))
        r = int(robot_id)
        self.rec.log(f"fitness/{r}", rr.Scalars(float(fitness)))
        self.rec.log(f"sigma/{r}", rr.Scalars(float(sigma)))
        self.rec.log(f"restarts/{r}", rr.Scalars(float(restarts)))
        if sms_count >= 0:
            self.rec.log(f"sms_count/{r}", rr.Scalars(float(sms_count)))

    def log_series(
        self, robot_id: int, evaluations: np.ndarray, ticks: np.ndarray, values: dict
    ) -> None:
        """Many evaluation ends of one robot at once (columns: about 6 us a value, against
        150 us for one `log_evaluation` scalar on this project's machine)."""
        self._name_robots([robot_id])
        index = [
            rr.TimeColumn("evaluation", sequence=np.asarray(evaluations, np.int64)),
            rr.TimeColumn("tick", sequence=np.asarray(ticks, np.int64)),
        ]
        for name, column in values.items():
            self.rec.send_columns(
                f"{name}/{int(robot_id)}",
                indexes=index,
                columns=rr.Scalars.columns(scalars=np.asarray(column, np.float64)),
            )

    def log_sms(
        self,
        *,
        robot_id: int,
        evaluation: int,
        tick: int,
        path_xy: np.ndarray,
        clusters: np.ndarray,
        centroids: np.ndarray,
        counts: np.ndarray,
        inherited: int = 0,
        entity: str | None = None,
    ) -> int:
        """A recorded evaluation's trajectory, one point a step coloured by the sms cluster the
        step joined (its label: the cluster's visits, and for discovery whether the robot's
        table inherited it; new states are drawn larger), and the robot's table: visit counts
        as bar charts (new and inherited states apart) and centroids as a tensor. Returns the
        points logged (as many as the evaluation had steps)."""
        n = min(len(path_xy), len(clusters))
        clusters = np.asarray(clusters[:n], dtype=np.int64)
        counts = np.asarray(counts, dtype=np.int64)
        self.rec.set_time("evaluation", sequence=int(evaluation))
        self.rec.set_time("tick", sequence=int(tick))
        where = entity or f"arena/sms/{int(robot_id)}"
        # colours and labels per point (an annotation context of the clusters cost 30 ms an
        # evaluation to build), the labels shown on hover only
        label_of = np.array(
            [
                f"state {c}: {counts[c]} visits" + (" (inherited)" if c < inherited else "")
                for c in range(len(counts))
            ]
        )
        radii = np.where(clusters < inherited, 0.7, 1.2).astype(np.float32)
        self.rec.log(
            where,
            rr.Points2D(
                path_xy[:n], class_ids=clusters, colors=cluster_colors(clusters), radii=radii,
                labels=label_of[clusters].tolist(), show_labels=False,
            ),
        )  # fmt: skip
        base = f"clusters/{int(robot_id)}"
        new = counts.copy()
        new[:inherited] = 0
        self.rec.log(f"{base}/new", rr.BarChart(new, color=[70, 130, 220]))
        if inherited:
            old = np.zeros_like(counts)
            old[:inherited] = counts[:inherited]
            self.rec.log(f"{base}/inherited", rr.BarChart(old, color=[170, 170, 170]))
        if len(centroids):
            self.rec.log(
                f"{base}/centroids",
                rr.Tensor(np.asarray(centroids, np.float32), dim_names=("state", "sms")),
            )
        return n

    # -- the whole run -------------------------------------------------------------------------
    def log_event(self, text: str, *, tick: int | None = None, level: str = "INFO") -> None:
        if tick is not None:
            self.rec.set_time("tick", sequence=int(tick))
        self.rec.log("events", rr.TextLog(text, level=level))

    def add_visits(self, cells: np.ndarray) -> None:
        self.heat[np.asarray(cells, dtype=np.int64)] += 1

    def log_heatmap(self, tick: int, *, evaluation: int | None = None) -> None:
        self.rec.set_time("tick", sequence=int(tick))
        if evaluation is not None:
            self.rec.set_time("evaluation", sequence=int(evaluation))
        img = self.heat.reshape(self.grid.rows, self.grid.cols).astype(np.float32)
        peak = float(img.max()) or 1.0
        grey = (255.0 * img / peak).astype(np.uint8)
        self.rec.log("arena/heatmap", rr.Image(grey, color_model="L", opacity=0.6, draw_order=-1.0))

    def flush(self) -> None:
        """Push what is logged to the file. With a viewer attached the flush is only started:
        a blocking one raises when the viewer cannot be reached (closed by its user, say),
        and the run must go on regardless, into its file."""
        if self.viewer_url:
            self.rec.flush(timeout_sec=0.0)
        else:
            self.rec.flush()

    def close(self) -> None:
        try:
            self.rec.flush(timeout_sec=2.0 if self.viewer_url else 1e38)
        except RuntimeError as err:  # the viewer's sink; the file sink has what was logged
            log.warning(
                "the viewer at %s did not get the whole recording: %s", self.viewer_url, err
            )
        self.rec.disconnect()


class RunRecording:
    """The recording of one in-process run (``run-NN/recording.rrd``, ``replicate --record``):
    the arena, the best individual so far (its trajectory coloured by sms cluster, logged each
    time a new best appears, at ``arena/best``), the heat map of all its individuals every
    `heat_every` evaluations, and its fitness, sigma, sms count and restarts per evaluation,
    with the swarm's blueprint. A resumed run records into ``recording-2.rrd`` (and so on)."""

    def __init__(
        self,
        directory: Path,
        arena: Arena,
        grid: CellGrid,
        *,
        run: int,
        steps: int,
        robot: RobotConfig | None = None,
        sensors: SensorConfig | None = None,
        heat_every: int = 100,
    ) -> None:
        Path(directory).mkdir(parents=True, exist_ok=True)
        path = self.path = next_recording(directory)
        self.recorder = Recorder(path, arena, grid, robot=robot, sensors=sensors)
        self.run, self.steps, self.heat_every = run, steps, heat_every
        self.best = -np.inf
        self._last: tuple[int, int] = (0, 0)  # the last evaluation and its tick
        self._heat_dirty = False
        self._rows: list[tuple] = []  # evaluation, tick, fitness, sigma, sms count, restarts

    def evaluation(
        self,
        *,
        evaluation: int,
        fitness: float,
        sigma: float,
        sms_count: int,
        restarts: int,
        cells: np.ndarray,
        path_xy: np.ndarray | None,
        sms: object | None = None,
    ) -> None:
        """One evaluation's end; `sms` an `SmsTrace` for fitnesses that cluster."""
        rec = self.recorder
        tick = (evaluation + 1) * self.steps
        self._last = (evaluation, tick)
        self._rows.append((evaluation, tick, fitness, sigma, sms_count, restarts))
        rec.add_visits(cells)
        self._heat_dirty = True
        if (evaluation + 1) % self.heat_every == 0:
            self._flush()
        if fitness > self.best and path_xy is not None:
            self.best = fitness
            if sms is not None:
                rec.log_sms(
                    robot_id=self.run, evaluation=evaluation, tick=tick, path_xy=path_xy,
                    clusters=sms.clusters, centroids=sms.centroids, counts=sms.counts,
                    inherited=sms.inherited, entity="arena/best",
                )  # fmt: skip
            else:  # a fitness that does not cluster: the trajectory alone
                rec.rec.set_time("evaluation", sequence=int(evaluation))
                rec.rec.set_time("tick", sequence=int(tick))
                rec.rec.log("arena/best", rr.Points2D(path_xy, radii=1.5, colors=[70, 130, 220]))
            rec.log_event(f"evaluation {evaluation}: a new best, fitness {fitness:.6g}", tick=tick)

    def resume(self, table: dict, cells: list[np.ndarray]) -> None:
        """A resumed run's new recording starts with the series and heat map of the rows its
        run directory already holds (`table`: evaluations.csv as columns; `cells`: each
        evaluation's visited cells on the metric grid), as a restarted observer's does."""
        evaluations = np.asarray(table["evaluation"], dtype=np.int64)
        if not len(evaluations):
            return
        values = {k: np.asarray(table[k], float) for k in ("fitness", "sigma", "restarts")}
        if (np.asarray(table["sms_count"]) >= 0).all():
            values["sms_count"] = np.asarray(table["sms_count"], float)
        ticks = (evaluations + 1) * self.steps
        self.recorder.log_series(self.run, evaluations, ticks, values)
        self.best = float(np.max(values["fitness"]))  # a better one is the next new best
        for c in cells:
            self.recorder.add_visits(c)
        self.recorder.log_heatmap(int(ticks[-1]), evaluation=int(evaluations[-1]))
        self._last = (int(evaluations[-1]), int(ticks[-1]))
        self.recorder.log_event(
            f"resumed after evaluation {int(evaluations[-1])}", tick=int(ticks[-1])
        )

    def _flush(self) -> None:
        """The series of the evaluations since the last flush, and the heat map."""
        if self._rows:
            e, t, f, s, n, r = (np.array(c) for c in zip(*self._rows, strict=True))
            values = {"fitness": f, "sigma": s, "restarts": r}
            if (n >= 0).all():
                values["sms_count"] = n
            self.recorder.log_series(self.run, e, t, values)
            self._rows = []
        if self._heat_dirty:
            evaluation, tick = self._last
            self.recorder.log_heatmap(tick, evaluation=evaluation)
            self._heat_dirty = False

    def close(self) -> None:
        self._flush()
        self.recorder.close()


# -- a viewer's picture (deploy/screenshot.sh) ---------------------------------------------------
def last_tick(rrd: Path) -> int:
    """The largest ``tick`` of a recording's time-varying data."""
    from rerun.chunk import RrdReader

    last = 0
    for chunk in RrdReader(rrd).stream():
        if chunk.is_static or "tick" not in chunk.timeline_names:
            continue
        ticks = [t for t in chunk.to_record_batch().column("tick").to_pylist() if t is not None]
        last = max(last, *ticks) if ticks else last
    return int(last)


def screenshot(
    url: str, rrd: Path, *, alive: Callable[[], bool], timeout_s: float = 60.0
) -> bytes | None:
    """A PNG of the viewer at `url` showing `rrd` at its last tick, once it has loaded (the
    plain ``--screenshot-to`` fires before a large file has); None if no viewer answers
    while `alive` says its process runs."""
    import rerun.experimental as rx

    deadline = time.monotonic() + timeout_s
    client = None
    while client is None:
        if not alive() or time.monotonic() > deadline:
            return None
        try:
            client = rx.ViewerClient.connect(url)
        except Exception:  # not listening yet
            time.sleep(0.5)
    client.open(str(Path(rrd).resolve()))
    time.sleep(3.0)  # the views lay out and the notifications fade
    client.set_time("tick", sequence=last_tick(rrd), play_state="paused")
    time.sleep(2.0)
    return client.take_screenshot()
