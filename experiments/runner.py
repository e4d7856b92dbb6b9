"""The in-process runner: many runs of one arena stepped together, one tick at a time.

It drives the same `World` and `AgentBatch` cores as the networked swarm, in isolated mode
(every run has its own copy of the arena), with the exchange of the lockstep clock:

1. every robot's agent answers the world's sense with an act;
2. the world steps; the visit tracker records every robot's position;
3. for robots whose act was the last step of an evaluation, the world's trace of that
   evaluation is kept and, under protocol ``paper``, the robot is put back at the start;
4. the next sense carries the readings, the motion achieved and (for novelty) the position;
   an agent ends an evaluation when it receives the motion of its last step, and its report
   is written beside the world's trace, followed by the robot's checkpoint.

Run k of every (arena, fitness) uses `robot_seed(seed, k)`, so runs are independent of how
they are batched, and a resumed run continues exactly where its checkpoint left it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.config import ExperimentConfig
from observer.results import RunFiles, evaluation_row
from robot_agent.agent import AgentBatch, robot_seed
from swarm_protocol import codec
from swarm_protocol.messages import Sense
from world_server.arena import load_arena
from world_server.trace import Trace, VisitTracker, coarsen
from world_server.world import World


@dataclass(frozen=True, order=True)
class Job:
    """One run of the protocol: a fitness in an arena, with run index k."""

    arena: str
    fitness: str
    run: int

    def directory(self, root: Path) -> Path:
        return Path(root) / self.arena / self.fitness / f"run-{self.run:02d}"


Progress = Callable[[Job, int, int], None]  # (job, evaluations done, robot-steps done)


def run_arena(
    jobs: Sequence[Job], config: ExperimentConfig, root: Path, *, progress: Progress | None = None
) -> None:
    """Run (or resume) every job, all in one arena, to the end of its budget."""
    arenas = {j.arena for j in jobs}
    if len(arenas) != 1:
        raise ValueError(f"run_arena takes jobs of one arena, got {sorted(arenas)}")
    jobs = sorted(jobs, key=lambda j: (j.fitness, j.run))
    arena = load_arena(arenas.pop())
    cfg, steps = config, config.run.steps
    world = World(
        arena,
        mode="isolated",
        robot=cfg.robot,
        sensors=cfg.world.sensors,
        physics=cfg.world.physics,
    )
    k = len(jobs)
    world.add_robots(k)
    ids = list(range(k))
    agent = AgentBatch(
        ids,
        [j.fitness for j in jobs],
        [robot_seed(cfg.run.seed, j.run) for j in jobs],
        config=cfg.agent(),
        robot=cfg.robot,
    )
    tracker = VisitTracker(arena, k, goal_radius_units=cfg.metrics.goal_radius_units)
    fine, metric = tracker.grid, arena.grid(cfg.metrics.cell_sides[0])
    files = [RunFiles(j.directory(root)) for j in jobs]
    embodied = cfg.run.protocol == "embodied"
    for row, f in enumerate(files):
        done, state = f.resume()
        if state is not None:
            saved = codec.unpackb(state)
            agent.set_state(row, saved["agent"])
            if embodied:
                world.place([row], np.array([saved["pose"][:2]]), np.array([saved["pose"][2]]))
        if progress is not None:
            progress(jobs[row], done, done * steps)
    pending: list[Trace | None] = [None] * k
    try:
        sense = Sense(0, agent.robot_ids, world.sense(), np.zeros(k), np.zeros(k), world.xy)
        tick = 0
        while True:
            act, reports = agent.act(sense)
            for rep in reports:
                row = rep.robot_id
                trace = pending[row]
                pending[row] = None
                cells = len(coarsen(trace.fine_cells, fine, metric))
                files[row].append(
                    evaluation_row(
                        rep, trace, cells_visited=cells, tick=(rep.evaluation + 1) * steps
                    ),
                    trace.fine_cells,
                )
                pose = [trace.end_xy[0], trace.end_xy[1], trace.end_heading_rad]
                state = codec.packb({"agent": agent.get_state(row), "pose": pose})
                files[row].checkpoint(rep.evaluation + 1, state)
                if progress is not None:
                    progress(jobs[row], rep.evaluation + 1, (rep.evaluation + 1) * steps)
            if act.done.all():
                return
            res = world.step(act.commands)
            tracker.record(res.xy, res.translation_units)
            tick += 1
            readings = res.readings
            # an AgentBatch steps all its robots together: act.step[0] is every robot's step
            ends = np.flatnonzero(~act.done) if act.step[0] == steps - 1 else ()
            if len(ends):
                for row in ends:
                    pending[row] = tracker.finish(row, res.xy[row], res.heading_rad[row])
                if not embodied:
                    world.reset(ends)
                    readings = world.sense()
            sense = Sense(
                tick, agent.robot_ids, readings, res.translation_units, res.rotation_deg, res.xy
            )
    finally:
        for f in files:
            f.close()
