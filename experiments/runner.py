"""The in-process runner: many runs of one arena stepped together, one tick at a time.

It drives the same cores as the networked swarm, without Zenoh: an `AgentBatch` for the
robots' brains and a `WorldLoop` for the world's side, exchanging the lockstep clock's
messages. Per tick:

1. every robot's agent answers the loop's `Sense` with an act; an agent ends an evaluation
   when it receives the motion of its last step, and its report meets the loop's trace of
   that evaluation (`Pairs`): the row is written, then the robot's checkpoint;
2. the loop takes the acts and steps (it ends evaluations, resets robots under protocol
   ``paper``, records visits: `world_server.loop`).

Robots are isolated by default (each in its own copy of the arena, the paper's setting); with
``[world] mode = "shared"`` the runs of a batch share one arena and sense and touch each
other, as a shared swarm's robots do. An isolated batch is stepped in blocks of
`BLOCK_ROBOTS` runs, one block's ticks up to an evaluation's end after the other's, so that
what a tick touches stays in the caches. Run k of every (arena, fitness) uses
`robot_seed(seed, k)`, so runs are independent of how they are batched (when isolated), and
a resumed run continues exactly where its checkpoint left it: under protocol ``embodied`` the
checkpoint holds where the robot's next evaluation starts, and the robot is put back there.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from experiments.config import ExperimentConfig
from experiments.fused import FusedTicks
from observer.results import Pairs, RunFiles, evaluation_row
from observer.summary import Job
from robot_agent.agent import AgentBatch, robot_seed
from swarm_protocol import codec
from swarm_protocol.files import FILES_PER_RUN, allow_open_files
from world_server.arena import Arena, CellGrid, load_arena
from world_server.loop import WorldLoop
from world_server.trace import FINE_CELL_UNITS, coarsen, coarsen_all
from world_server.world import World

__all__ = ["Job", "Progress", "run_arena"]

Progress = Callable[[Job, int, int], None]  # (job, evaluations done, robot-steps done)


# An isolated arena's runs are stepped in blocks of at most this many robots, each block in
# its own World with its own AgentBatch, one block's compiled stretch (`FusedTicks`) after the
# other's. Runs are independent there, so this changes no result; it keeps what a stretch
# touches every tick (the clusterers' tables, pymunk's bodies and arena copies) small enough to
# stay in the caches. Measured with `benchmarks.bench.bench_pipeline`, one core, 2026-12-18:
# - all in one block, steps=400: 451,892 / 432,907 / 408,969 / 276,635 robot-steps/s at
#   N = 64 / 128 / 256 / 1024 (curiosity);
# - N = 1024, steps=400, blocks of 16 / 32 / 64 / 128: 464,374-470,634 / 454,866 /
#   467,118-474,439 / 420,761 (curiosity);
# - N = 64, steps=2000, blocks of 8 / 16 / 32 / 64: curiosity 575,768 / 574,054-609,367 /
#   548,875-595,949 / 577,265-580,782; discovery 569,616-583,818 / 573,628 / 549,338-553,249
#   at 16 / 32 / 64; novelty 663,096-671,670 / 672,911 / 644,655-649,722.
# 16 and 32 are alike; 32 makes fewer Worlds.
BLOCK_ROBOTS = 32


def run_arena(
    jobs: Sequence[Job],
    config: ExperimentConfig,
    root: Path,
    *,
    progress: Progress | None = None,
    record: bool = False,
) -> None:
    """Run (or resume) every job, all in one arena, to the end of its budget; with `record`,
    each run also writes its Rerun recording (`observer.recorder.RunRecording`).

    In an isolated arena the jobs go in blocks of `BLOCK_ROBOTS`, stepped in turn: each block
    runs its ticks up to its next evaluation end, then the next block does. Every run reports
    evaluation ``e`` before any reports ``e + 1`` (when they all started from the same one).
    In a shared arena the robots meet, so all jobs are one block."""
    arenas = {j.arena for j in jobs}
    if len(arenas) != 1:
        raise ValueError(f"run_arena takes jobs of one arena, got {sorted(arenas)}")
    jobs = sorted(jobs, key=lambda j: (j.fitness, j.run))
    arena = load_arena(arenas.pop())
    # every block's files stay open while the runs go on (a recording adds its .rrd)
    per_run = FILES_PER_RUN + (1 if record else 0)
    allow_open_files(len(jobs), f"{len(jobs)} runs in {arena.name}", per_run=per_run)
    size = len(jobs) if config.world.mode == "shared" else BLOCK_ROBOTS
    grids = arena.grid(FINE_CELL_UNITS), arena.grid(config.metrics.cell_sides[0])
    with contextlib.ExitStack() as stack:
        blocks = []
        for first in range(0, len(jobs), size):
            block = _Block(
                jobs[first : first + size], first, arena, grids, config, root, progress, record
            )
            stack.callback(block.close)
            blocks.append(block)
        while blocks:
            blocks = [b for b in blocks if b.advance()]


class _Block:
    """Runs stepped together, the first of them job `first` of all: their World and loop,
    their AgentBatch, their files (and recordings), resumed from their checkpoints. `grids`:
    the arena's fine grid (the traces' cells) and its metric grid."""

    def __init__(
        self,
        jobs: Sequence[Job],
        first: int,
        arena: Arena,
        grids: tuple[CellGrid, CellGrid],
        config: ExperimentConfig,
        root: Path,
        progress: Progress | None,
        record: bool,
    ) -> None:
        cfg, steps = config, config.run.steps
        self.jobs, self.first, self.progress = jobs, first, progress
        world = World(
            arena, mode=cfg.world.mode, robot=cfg.robot, sensors=cfg.world.sensors,
            physics=cfg.world.physics,
        )  # fmt: skip
        self.loop = loop = WorldLoop(
            world, steps=steps, protocol=cfg.run.protocol,
            goal_radius_units=cfg.metrics.goal_radius_units, record_paths=record,
        )  # fmt: skip
        # a robot's id is its job's place among all the jobs (a checkpoint holds it), the
        # block's first plus its row in the block; in a shared arena, its start slot too
        self.ids = ids = tuple(range(first, first + len(jobs)))
        self.slots = slots = loop.add(ids)
        self.agent = agent = AgentBatch(
            list(ids),
            [j.fitness for j in jobs],
            [robot_seed(cfg.run.seed, j.run) for j in jobs],
            config=cfg.agent(),
            robot=cfg.robot,
            record_sms_every=1 if record else 0,
        )
        self.fine, self.metric = grids
        self.steps = steps
        self.embodied = cfg.run.protocol == "embodied"
        self.files: list[RunFiles] = []
        self.recordings: list = []
        try:
            self.files = [RunFiles(j.directory(root)) for j in jobs]
            if record:
                from observer.recorder import RunRecording  # rerun, only for a recorded run

                self.recordings = [
                    RunRecording(
                        j.directory(root),
                        arena,
                        self.metric,
                        run=j.run,
                        steps=steps,
                        robot=cfg.robot,
                        sensors=cfg.world.sensors,
                    )
                    for j in jobs
                ]
            self._resume()
            self.pairs = Pairs()
            self.fused = FusedTicks(agent, loop, slots)
            self.sense = loop.sense(slots, ids, tick=loop.tick, position=True)
        except BaseException:
            self.close()
            raise

    def _resume(self) -> None:
        for row, f in enumerate(self.files):
            done, state = f.resume()
            if self.recordings and done:
                cells = coarsen_all(f.table.read_visits()[:done], self.fine, self.metric)
                self.recordings[row].resume(f.table.read_table(), cells)
            if state is not None:
                saved = codec.unpackb(state)
                self.agent.set_state(row, saved["agent"])
                if self.embodied and saved.get("pose") is not None:
                    self.loop.place(self.slots[[row]], np.array([saved["pose"]]))
            if self.progress is not None:
                self.progress(self.jobs[row], done, done * self.steps)

    def advance(self) -> bool:
        """The compiled ticks up to the next evaluation's end (if there are any from here),
        then one tick in Python; False once every run has finished."""
        agent, loop, slots, ids = self.agent, self.loop, self.slots, self.ids
        if self.fused.run():
            self.sense = loop.sense(slots, ids, tick=loop.tick, position=True)
        act, reports = agent.act(self.sense, copy=False)  # taken before the next act
        if reports:  # a recorded evaluation's sms come with its report
            sms_of = {t.robot_id: t for t in agent.sms_traces}
            agent.sms_traces.clear()
        for report in reports:
            met = self.pairs.report(report)  # its trace came with the last step
            assert met is not None, f"no trace for {report}"
            _, trace = met
            row = report.robot_id - self.first
            cells = coarsen(trace.fine_cells, self.fine, self.metric)
            done = report.evaluation + 1
            if self.recordings:
                self.recordings[row].evaluation(
                    evaluation=report.evaluation, fitness=report.fitness,
                    sigma=report.sigma, sms_count=report.sms_count,
                    restarts=report.restarts, cells=cells, path_xy=trace.path_xy,
                    sms=sms_of.get(report.robot_id),
                )  # fmt: skip
            self.files[row].append(
                evaluation_row(report, trace, cells_visited=len(cells), tick=done * self.steps),
                trace.fine_cells,
                trace.fine_steps,
            )
            pose = [*trace.end_xy, trace.end_heading_rad] if self.embodied else None
            state = codec.packb({"agent": agent.get_state(row), "pose": pose})
            self.files[row].checkpoint(done, state)
            if self.progress is not None:
                self.progress(self.jobs[row], done, done * self.steps)
        if agent.finished:
            return False
        loop.take_act(slots, act)
        for ended in loop.step():
            self.pairs.trace(ended.robot_id, ended.evaluation, ended.trace)
        self.sense = loop.sense(slots, ids, tick=loop.tick, position=True)
        return True

    def close(self) -> None:
        for f in self.files:
            f.close()
        for r in self.recordings:
            r.close()
