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
other, as a shared swarm's robots do. Run k of every (arena, fitness) uses
`robot_seed(seed, k)`, so runs are independent of how they are batched (when isolated), and
a resumed run continues exactly where its checkpoint left it: under protocol ``embodied`` the
checkpoint holds where the robot's next evaluation starts, and the robot is put back there.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from experiments.config import ExperimentConfig
from experiments.fused import FusedTicks
from observer.results import Pairs, RunFiles, evaluation_row
from observer.summary import Job
from robot_agent.agent import AgentBatch, robot_seed
from swarm_protocol import codec
from world_server.arena import load_arena
from world_server.loop import WorldLoop
from world_server.trace import FINE_CELL_UNITS, coarsen, coarsen_all
from world_server.world import World

__all__ = ["Job", "Progress", "run_arena"]

Progress = Callable[[Job, int, int], None]  # (job, evaluations done, robot-steps done)


def run_arena(
    jobs: Sequence[Job],
    config: ExperimentConfig,
    root: Path,
    *,
    progress: Progress | None = None,
    record: bool = False,
) -> None:
    """Run (or resume) every job, all in one arena, to the end of its budget; with `record`,
    each run also writes its Rerun recording (`observer.recorder.RunRecording`)."""
    arenas = {j.arena for j in jobs}
    if len(arenas) != 1:
        raise ValueError(f"run_arena takes jobs of one arena, got {sorted(arenas)}")
    jobs = sorted(jobs, key=lambda j: (j.fitness, j.run))
    arena = load_arena(arenas.pop())
    cfg, steps = config, config.run.steps
    world = World(
        arena, mode=cfg.world.mode, robot=cfg.robot, sensors=cfg.world.sensors,
        physics=cfg.world.physics,
    )  # fmt: skip
    loop = WorldLoop(
        world, steps=steps, protocol=cfg.run.protocol,
        goal_radius_units=cfg.metrics.goal_radius_units, record_paths=record,
    )  # fmt: skip
    k = len(jobs)
    ids = tuple(range(k))  # a robot's row in the batch, and its start slot in a shared arena
    slots = loop.add(ids)
    agent = AgentBatch(
        list(ids),
        [j.fitness for j in jobs],
        [robot_seed(cfg.run.seed, j.run) for j in jobs],
        config=cfg.agent(),
        robot=cfg.robot,
        record_sms_every=1 if record else 0,
    )
    fine, metric = arena.grid(FINE_CELL_UNITS), arena.grid(cfg.metrics.cell_sides[0])
    files = [RunFiles(j.directory(root)) for j in jobs]
    embodied = cfg.run.protocol == "embodied"
    recordings = []
    if record:
        from observer.recorder import RunRecording  # rerun, only for a recorded experiment

        recordings = [
            RunRecording(
                j.directory(root),
                arena,
                metric,
                run=j.run,
                steps=steps,
                robot=cfg.robot,
                sensors=cfg.world.sensors,
            )
            for j in jobs
        ]
    for row, f in enumerate(files):
        done, state = f.resume()
        if recordings and done:
            cells = coarsen_all(f.table.read_visits()[:done], fine, metric)
            recordings[row].resume(f.table.read_table(), cells)
        if state is not None:
            saved = codec.unpackb(state)
            agent.set_state(row, saved["agent"])
            if embodied and saved.get("pose") is not None:
                loop.place(slots[[row]], np.array([saved["pose"]]))
        if progress is not None:
            progress(jobs[row], done, done * steps)
    pairs = Pairs()
    try:
        fused = FusedTicks(agent, loop, slots)
        sense = loop.sense(slots, ids, tick=loop.tick, position=True)
        while True:
            if fused.run():  # the ticks up to the next evaluation's end, compiled
                sense = loop.sense(slots, ids, tick=loop.tick, position=True)
            act, reports = agent.act(sense, copy=False)  # taken before the next act
            if reports:  # a recorded evaluation's sms come with its report
                sms_of = {t.robot_id: t for t in agent.sms_traces}
                agent.sms_traces.clear()
            for report in reports:
                met = pairs.report(report)  # its trace came with the last step
                assert met is not None, f"no trace for {report}"
                _, trace = met
                row = report.robot_id
                cells = coarsen(trace.fine_cells, fine, metric)
                done = report.evaluation + 1
                if recordings:
                    recordings[row].evaluation(
                        evaluation=report.evaluation, fitness=report.fitness,
                        sigma=report.sigma, sms_count=report.sms_count,
                        restarts=report.restarts, cells=cells, path_xy=trace.path_xy,
                        sms=sms_of.get(row),
                    )  # fmt: skip
                files[row].append(
                    evaluation_row(report, trace, cells_visited=len(cells), tick=done * steps),
                    trace.fine_cells,
                    trace.fine_steps,
                )
                pose = [*trace.end_xy, trace.end_heading_rad] if embodied else None
                state = codec.packb({"agent": agent.get_state(row), "pose": pose})
                files[row].checkpoint(done, state)
                if progress is not None:
                    progress(jobs[row], done, done * steps)
            if agent.finished:
                return
            loop.take_act(slots, act)
            for ended in loop.step():
                pairs.trace(ended.robot_id, ended.evaluation, ended.trace)
            sense = loop.sense(slots, ids, tick=loop.tick, position=True)
    finally:
        for f in files:
            f.close()
        for r in recordings:
            r.close()
