"""The Rerun recording of a run: the arena once, robots and their trails, heat maps, series.

The only module that imports rerun (pinned to 0.41; its API changed across versions). It logs
through an explicit `RecordingStream` saving to a file, so tests point it at a temporary
``.rrd`` and read it back with ``rerun.chunk.RrdReader``. Entities:

- ``arena/walls`` (static line strips), ``arena/goal`` (static point, the goal radius);
- ``arena/robots`` (points labelled by robot id), ``arena/headings`` (arrows) and
  ``arena/trails`` (the last positions of each robot), on the ``tick`` timeline;
- ``arena/heatmap``: visit counts of all evaluations so far, a grey image scaled to arena units;
- ``robots/<id>/{fitness,sigma,sms_count,restarts}``: one scalar per evaluation end, on the
  ``evaluation`` and ``tick`` timelines.

Poses arrive decimated by the world (``--snapshot-every``) and are decimated again here
(``pose_every`` ticks), which keeps a long recording small (see `bench`).
"""

from __future__ import annotations

import uuid
from collections import deque
from pathlib import Path

import numpy as np
import rerun as rr

from world_server.arena import Arena, CellGrid


class Recorder:
    def __init__(
        self,
        path: Path,
        arena: Arena,
        grid: CellGrid,
        *,
        pose_every: int = 10,
        trail_length: int = 30,
        recording_id: str | None = None,
    ) -> None:
        self.path = Path(path)
        self.grid = grid
        self.pose_every = max(1, pose_every)
        self.trail_length = trail_length
        self.rec = rr.RecordingStream(
            "curiosity-swarm", recording_id=recording_id or str(uuid.uuid4())
        )
        self.rec.save(str(self.path))
        rr.set_log_time_enabled(False, recording=self.rec)
        self._trails: dict[int, deque] = {}
        self._last_pose_tick: int | None = None
        self.heat = np.zeros(grid.n_cells, dtype=np.int64)
        walls = [[(w[0], w[1]), (w[2], w[3])] for w in arena.walls]
        self.rec.log(
            "arena/walls", rr.LineStrips2D(walls, radii=0.6, colors=[40, 40, 40]), static=True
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

    def log_poses(
        self, tick: int, robot_ids: tuple[int, ...], xy: np.ndarray, heading_rad: np.ndarray
    ) -> bool:
        """Robots at `tick` (skipped unless pose_every ticks passed); True if logged."""
        if self._last_pose_tick is not None and tick - self._last_pose_tick < self.pose_every:
            return False
        self._last_pose_tick = tick
        self.rec.set_time("tick", sequence=int(tick))
        ids = np.asarray(robot_ids)
        self.rec.log(
            "arena/robots",
            rr.Points2D(xy, radii=8.0, class_ids=ids, labels=[str(r) for r in robot_ids]),
        )
        vec = 12.0 * np.stack([np.cos(heading_rad), np.sin(heading_rad)], axis=1)
        self.rec.log("arena/headings", rr.Arrows2D(origins=xy, vectors=vec, class_ids=ids))
        for r, p in zip(robot_ids, xy, strict=True):
            self._trails.setdefault(int(r), deque(maxlen=self.trail_length)).append(p.copy())
        strips = [np.array(t) for r, t in sorted(self._trails.items()) if len(t) > 1]
        if strips:
            self.rec.log("arena/trails", rr.LineStrips2D(strips, radii=0.8))
        return True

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
        self.rec.set_time("evaluation", sequence=int(evaluation))
        self.rec.set_time("tick", sequence=int(tick))
        base = f"robots/{robot_id}"
        self.rec.log(f"{base}/fitness", rr.Scalars(float(fitness)))
        self.rec.log(f"{base}/sigma", rr.Scalars(float(sigma)))
        self.rec.log(f"{base}/restarts", rr.Scalars(float(restarts)))
        if sms_count >= 0:
            self.rec.log(f"{base}/sms_count", rr.Scalars(float(sms_count)))

    def add_visits(self, cells: np.ndarray) -> None:
        self.heat[np.asarray(cells, dtype=np.int64)] += 1

    def log_heatmap(self, tick: int) -> None:
        self.rec.set_time("tick", sequence=int(tick))
        img = self.heat.reshape(self.grid.rows, self.grid.cols).astype(np.float32)
        peak = float(img.max()) or 1.0
        grey = (255.0 * img / peak).astype(np.uint8)
        self.rec.log("arena/heatmap", rr.Image(grey, color_model="L", opacity=0.6, draw_order=-1.0))

    def flush(self) -> None:
        self.rec.flush()

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
