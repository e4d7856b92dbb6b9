"""The brains of K robots in one process, stepped together: sense in, act out.

Per tick (`AgentBatch.act`), vectorised over the K robots:

1. the previous tick is completed with the motion the world reports for it and handed to
   each fitness group (``observe``);
2. if the evaluation's T ticks are done, each robot's evaluation ends, one robot at a time:
   ``score`` -> ``tell`` the ES -> the fitness ``concludes`` -> checkpointable state ->
   ``ask`` the next genome -> ``begin``;
3. the controllers map the readings to motor outputs; the sensori-motor vector is the
   readings followed by the outputs mapped to [0, 1] (d = 10); the outputs become commands.

Every robot has its own random streams, spawned from its own `SeedSequence`, so robot k
evolves the same alone or batched with others. K = 1 is one robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot_agent import controller as _controller
from robot_agent.clustering import EpsilonMeans
from robot_agent.controller import N_INPUTS, ControllerConfig, MLPController
from robot_agent.evolution import EvolutionConfig, OnePlusOneES, Outcome
from robot_agent.fitness import FITNESSES, Fitness, FitnessContext, TickView
from robot_agent.fitness.base import ClusterView
from robot_agent.fitness.curiosity import CuriosityConfig
from robot_agent.fitness.discovery import DiscoveryConfig
from robot_agent.fitness.displacement import DisplacementConfig
from robot_agent.fitness.novelty import NoveltyConfig
from swarm_protocol import PROTOCOL_VERSION, codec
from swarm_protocol.compiled import kernel
from swarm_protocol.messages import Act, EvalReport, Sense, SmsTrace
from swarm_protocol.robot import RobotConfig

SMS_DIM = N_INPUTS + 2
_STATE_FORMAT = 1
_new_tuple = tuple.__new__


@dataclass(frozen=True)
class FitnessConfig:
    """One table per fitness; ``max_clusters`` caps any robot's sms table."""

    curiosity: CuriosityConfig = field(default_factory=CuriosityConfig)
    discovery: DiscoveryConfig = field(default_factory=DiscoveryConfig)
    displacement: DisplacementConfig = field(default_factory=DisplacementConfig)
    novelty: NoveltyConfig = field(default_factory=NoveltyConfig)
    max_clusters: int = 1024

    def __post_init__(self) -> None:
        if self.max_clusters < 1:
            raise ValueError(f"max_clusters must be >= 1, got {self.max_clusters}")


@dataclass(frozen=True)
class AgentConfig:
    """A robot's budget (``evaluations`` of ``steps`` ticks) and its on-board components."""

    evaluations: int = 2000
    steps: int = 2000
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    evolution: EvolutionConfig = field(default_factory=EvolutionConfig)
    fitness: FitnessConfig = field(default_factory=FitnessConfig)

    def __post_init__(self) -> None:
        if self.evaluations < 1 or self.steps < 1:
            raise ValueError("evaluations and steps must be >= 1")


def robot_seed(seed: int, robot: int) -> np.random.SeedSequence:
    """The seed of run / robot k: derived from (seed, k) only."""
    return np.random.SeedSequence(entropy=seed, spawn_key=(robot,))


@dataclass
class _Group:
    name: str
    rows: np.ndarray  # batch rows of this group, in order
    index: slice | np.ndarray  # how to take them from batch arrays
    fitness: Fitness


class AgentBatch:
    """K robots' brains. ``robot_ids[i]`` runs fitness ``fitnesses[i]`` from ``seeds[i]``.

    With ``record_sms_every`` E > 0, every E-th evaluation (0, E, 2E, ...) of a robot whose
    fitness clusters online keeps the index of the sensori-motor state each step joined; its
    end leaves an `SmsTrace` in ``sms_traces`` (taken by the caller) for the recording.
    """

    def __init__(
        self,
        robot_ids: list[int],
        fitnesses: list[str],
        seeds: list[np.random.SeedSequence],
        *,
        config: AgentConfig | None = None,
        robot: RobotConfig | None = None,
        record_sms_every: int = 0,
    ) -> None:
        if record_sms_every < 0:
            raise ValueError(f"record_sms_every must be >= 0, got {record_sms_every}")
        if not (len(robot_ids) == len(fitnesses) == len(seeds)) or not robot_ids:
            raise ValueError("need one fitness and one seed per robot id, and at least one robot")
        unknown = sorted(set(fitnesses) - set(FITNESSES))
        if unknown:
            raise ValueError(f"unknown fitness {unknown}; known: {sorted(FITNESSES)}")
        self.config = config or AgentConfig()
        self.robot = robot or RobotConfig()
        self.robot_ids = tuple(int(r) for r in robot_ids)
        self.fitness_names = list(fitnesses)
        self.k = len(robot_ids)
        self.controller = MLPController(self.config.controller)
        streams = [s.spawn(2) for s in seeds]
        self.es = [
            OnePlusOneES(
                self.controller.n_weights, np.random.default_rng(es_seed), self.config.evolution
            )
            for es_seed, _ in streams
        ]
        aux = [np.random.default_rng(aux_seed) for _, aux_seed in streams]
        self.groups = self._build_groups(aux)
        self._observers = [g for g in self.groups if g.fitness.observes_ticks]
        self._cluster_rows, self.clusters = self._build_clusterer()
        self._group_of = np.zeros(self.k, dtype=np.int64)
        self._row_in_group = np.zeros(self.k, dtype=np.int64)
        for gi, g in enumerate(self.groups):
            self._group_of[g.rows] = gi
            self._row_in_group[g.rows] = np.arange(len(g.rows))
        self.uses_position = np.array([FITNESSES[f][0].uses_position for f in fitnesses])
        self.genomes = np.zeros((self.k, self.controller.n_weights))
        self.evaluation = np.zeros(self.k, dtype=np.int64)
        self.step = 0
        self.done = np.zeros(self.k, dtype=bool)
        self.finished = False  # ``done.all()`` as a bool, for the loops that test it every tick
        self._scale = np.array([self.robot.max_translation_units, self.robot.max_rotation_deg])
        # what the robots sensed and did at the last tick, completed by the next sense and
        # handed to the fitnesses then: readings (K, 8), motor outputs (K, 2), sms (K, d)
        self._readings = np.zeros((self.k, N_INPUTS))
        self._motors = np.zeros((self.k, 2))
        self._sms = np.zeros((self.k, SMS_DIM))
        # the clustering robots' rows of it: a view where they are contiguous (as they are in
        # a one-fitness batch), one numpy call less a tick; else picked every tick
        rows = self._cluster_rows
        self._clustered_sms = self._sms[rows] if isinstance(rows, slice) else None
        self._commands = np.zeros((self.k, 2))
        self._pending = False
        self._tick_kernel = _tick()
        self._hidden = self.config.controller.hidden
        self._units = np.zeros((self.k, self._hidden))  # the brain's hidden units (`_tick`)
        self._step_of = np.zeros(self.k, dtype=np.int64)
        # the recording: per robot, its row in the clusterer (-1: its fitness does not cluster
        # online), and the states the steps of a recorded evaluation joined
        self.record_sms_every = record_sms_every
        self._cluster_pos = np.full(self.k, -1, dtype=np.int64)
        if self.clusters is not None:
            self._cluster_pos[self._cluster_rows] = np.arange(self.clusters.n_robots)
            if record_sms_every:
                # (steps, robots): a tick writes one contiguous row
                self._joined = np.zeros(
                    (self.config.steps, self.clusters.n_robots), dtype=np.uint16
                )
        self._recording = False
        self.sms_traces: list[SmsTrace] = []
        for row in range(self.k):
            self._start(row)  # after the clusterer exists: discovery loads its table
        self._update_recording()

    def _update_recording(self) -> None:
        """Whether this evaluation of any robot that clusters is one the recording shows."""
        e = self.record_sms_every
        self._recording = bool(
            e and self.clusters is not None
            and np.any((self.evaluation % e == 0) & ~self.done & (self._cluster_pos >= 0))
        )  # fmt: skip

    def _build_groups(self, aux: list[np.random.Generator]) -> list[_Group]:
        groups = []
        for name in dict.fromkeys(self.fitness_names):
            rows = np.flatnonzero(np.array(self.fitness_names) == name)
            contiguous = rows[-1] - rows[0] + 1 == len(rows)
            index = slice(int(rows[0]), int(rows[-1]) + 1) if contiguous else rows
            cls, _ = FITNESSES[name]
            ctx = FitnessContext(
                self.robot,
                self.config.steps,
                SMS_DIM,
                [aux[r] for r in rows],
                self.config.fitness.max_clusters,
            )
            groups.append(
                _Group(name, rows, index, cls(getattr(self.config.fitness, name), ctx, len(rows)))
            )
        return groups

    def _build_clusterer(self) -> tuple[slice | np.ndarray | None, EpsilonMeans | None]:
        """One epsilon-means for every robot whose fitness clusters online."""
        rows, eps, owners = [], [], []
        for g in self.groups:
            e = g.fitness.clustering_epsilon()
            if e is not None:
                rows.extend(g.rows.tolist())
                eps.extend([e] * len(g.rows))
                owners.append(g)
        if not rows:
            return None, None
        order = np.argsort(rows, kind="stable")
        rows_arr, eps_arr = np.array(rows)[order], np.array(eps)[order]
        clusters = EpsilonMeans(
            eps_arr, SMS_DIM, n_robots=len(rows_arr), max_clusters=self.config.fitness.max_clusters
        )
        position = {int(r): i for i, r in enumerate(rows_arr)}
        for g in owners:
            g.fitness.clusters = ClusterView(clusters, np.array([position[int(r)] for r in g.rows]))
        contiguous = rows_arr[-1] - rows_arr[0] + 1 == len(rows_arr)
        index = slice(int(rows_arr[0]), int(rows_arr[-1]) + 1) if contiguous else rows_arr
        return index, clusters

    # -- the per-tick interface ---------------------------------------------------------------
    def act(self, sense: Sense, *, copy: bool = True) -> tuple[Act, list[EvalReport]]:
        """Answer one `Sense` with one `Act`; returns the reports of evaluations that ended.

        ``copy=False``: the Act's arrays are the batch's own, valid until the next call, for a
        caller that is done with the Act by then (encodes it, or copies it into a world's
        arrays). It saves four copies a tick, which cost an agent process of a swarm 25 us:
        each call there finds caches the other processes flushed.

        The batch keeps none of the sense's arrays: a caller may reuse them for the next sense
        (`swarm_protocol.tickwire`)."""
        if sense.robot_ids != self.robot_ids:
            raise ValueError(
                f"sense for robots {sense.robot_ids}, this batch hosts {self.robot_ids}"
            )
        reports = self._observe(sense) if self._pending else []
        return self._brain(sense, copy), reports

    def _observe(self, sense: Sense) -> list[EvalReport]:
        """The last tick completed by `sense`: clustered, observed by the fitnesses that watch
        ticks, counted; the reports of the evaluations it ended."""
        if self.clusters is not None:
            sms = self._clustered_sms
            self.clusters.observe(self._sms[self._cluster_rows] if sms is None else sms)
            if self._recording:
                self._joined[self.step] = self.clusters.joined
        if self._observers:
            tick = TickView(
                self._readings, self._motors, self._sms, sense.translation_units,
                sense.rotation_deg,
            )  # fmt: skip
            for g in self._observers:
                g.fitness.observe(tick.rows(g.index))
        self.step += 1
        return [] if self.step != self.config.steps else self._ended(sense)

    def _ended(self, sense: Sense) -> list[EvalReport]:
        """The step just counted was an evaluation's last: the evaluations ended (their
        reports), and step 0 of the next."""
        reports = self._end_evaluations(sense)
        self.step = 0
        return reports

    def _brain(self, sense: Sense, copy: bool) -> Act:
        """This tick's motor outputs, sms vectors and commands from `sense`'s readings."""
        readings = sense.readings
        step = self._step_of
        try:  # the kernel refuses anything but a writable C-contiguous float64 (K, 8) array
            self._tick_kernel(
                self.genomes, readings, self._hidden, self._scale, self.done, self._readings,
                self._motors, self._sms, self._commands, self.step, step, self._units,
            )  # fmt: skip
        except TypeError:  # as the codec's and the world loop's are; a copy of any other
            readings = np.array(readings, dtype=np.float64, order="C")
            self._tick_kernel(
                self.genomes, readings, self._hidden, self._scale, self.done, self._readings,
                self._motors, self._sms, self._commands, self.step, step, self._units,
            )  # fmt: skip
        self._pending = True
        if not copy:  # the named tuple built without its Python-level __new__ (a frame less)
            return _new_tuple(Act, (
                sense.tick, self.robot_ids, self._commands, self.evaluation, step, self.done,
                None, PROTOCOL_VERSION,
            ))  # fmt: skip
        return Act(
            sense.tick,
            self.robot_ids,
            self._commands.copy(),
            self.evaluation.copy(),
            step.copy(),
            self.done.copy(),
        )

    # -- evaluations --------------------------------------------------------------------------
    def _start(self, row: int) -> None:
        """Ask the ES for robot `row`'s next genome and begin its evaluation."""
        self.genomes[row] = self.es[row].ask()
        g = self.groups[self._group_of[row]]
        g.fitness.begin(int(self._row_in_group[row]))

    def _end_evaluations(self, sense: Sense) -> list[EvalReport]:
        reports = []
        for row in np.flatnonzero(~self.done):
            reports.append(self._end_evaluation(int(row), sense))
        self.finished = bool(self.done.all())
        self._update_recording()
        return reports

    def _end_evaluation(self, row: int, sense: Sense) -> EvalReport:
        g = self.groups[self._group_of[row]]
        r = int(self._row_in_group[row])
        es = self.es[row]
        # a copy: a fitness may keep it (novelty's archive), the sense's arrays may be reused
        end_xy = None
        if sense.xy is not None and self.uses_position[row]:
            end_xy = sense.xy[row].copy()
        fitness = g.fitness.score(r, end_xy=end_xy)
        fresh = es.fresh_pending
        if not fresh:
            es.rescore_parent(g.fitness.baseline(r, es.parent_fitness))
        baseline = es.parent_fitness
        told = es.tell(fitness)
        g.fitness.conclude(
            r, accepted=told.outcome is Outcome.ACCEPTED, fresh=fresh, restarted=told.restarted
        )
        sms_count = g.fitness.sms_count(r)
        pos = int(self._cluster_pos[row])
        e = self.record_sms_every
        if e and pos >= 0 and self.evaluation[row] % e == 0:
            centroids, counts = self.clusters.table(pos)  # before the next evaluation begins
            self.sms_traces.append(
                SmsTrace(
                    self.robot_ids[row],
                    int(self.evaluation[row]),
                    self._joined[:, pos].copy(),
                    centroids.astype(np.float32),
                    counts,
                    g.fitness.inherited_states(r),
                )
            )
        report = EvalReport(
            robot_id=self.robot_ids[row],
            evaluation=int(self.evaluation[row]),
            tick=sense.tick,
            fitness=float(fitness),
            parent_fitness=float(baseline) if not fresh else math.nan,
            sigma=told.sigma,
            outcome=told.outcome.value,
            restarted=told.restarted,
            restarts=told.restarts,
            sms_count=-1 if sms_count is None else int(sms_count),
        )
        self.evaluation[row] += 1
        if self.evaluation[row] >= self.config.evaluations:
            self.done[row] = True
        else:
            self._start(row)
        return report

    # -- checkpointing ------------------------------------------------------------------------
    def get_state(self, row: int) -> bytes:
        """Robot `row`'s whole state at an evaluation boundary, as bytes.

        Valid when ``step == 0``: right after the `act` that ended an evaluation (or before
        the first tick). A batch restored with `set_state` and handed the same `Sense` again
        continues exactly as the original did.
        """
        if self.step != 0:
            raise RuntimeError("checkpoint a robot only at an evaluation boundary (step 0)")
        g = self.groups[self._group_of[row]]
        r = int(self._row_in_group[row])
        state: dict[str, Any] = {
            "format": _STATE_FORMAT,
            "robot_id": self.robot_ids[row],
            "fitness_name": self.fitness_names[row],
            "evaluation": int(self.evaluation[row]),
            "done": bool(self.done[row]),
            "genome": self.genomes[row].tobytes(),
            "es": self.es[row].get_state(),
            "fitness": g.fitness.get_state(r),
            "aux_rng": g.fitness.context.rngs[r].bit_generator.state,
        }
        return codec.packb(state)

    def set_state(self, row: int, data: bytes) -> None:
        """Resume robot `row` from `get_state` bytes (at the start of its next evaluation). The
        budget is this batch's: a run checkpointed at the end of a smaller one continues,
        exactly as a run that was never stopped (a sweep's final stage)."""
        state = codec.unpackb(data)
        if state.get("format") != _STATE_FORMAT:
            raise ValueError("not an agent checkpoint of this version")
        if (
            state["robot_id"] != self.robot_ids[row]
            or state["fitness_name"] != self.fitness_names[row]
        ):
            raise ValueError(
                f"checkpoint of robot {state['robot_id']} "
                f"({state['fitness_name']}), not of robot {self.robot_ids[row]}"
            )
        g = self.groups[self._group_of[row]]
        r = int(self._row_in_group[row])
        self.es[row].set_state(state["es"])
        g.fitness.set_state(r, state["fitness"])
        g.fitness.context.rngs[r].bit_generator.state = state["aux_rng"]
        self.evaluation[row] = state["evaluation"]
        self.done[row] = self.evaluation[row] >= self.config.evaluations  # this batch's budget
        self.genomes[row] = np.frombuffer(state["genome"], dtype=np.float64)
        if state["done"] and not self.done[row]:
            # a finished run given a larger budget: it goes on as it would have without the
            # stop, asking its ES for the next genome (`_end_evaluation`)
            self._start(row)
        elif not self.done[row]:
            g.fitness.begin(r)
        self.step = 0
        self._pending = False
        self.finished = bool(self.done.all())
        self._update_recording()


# the compiled callee, which `kernel` puts here when `_tick` is compiled
forward = None


@kernel(
    "void(f8[:, ::1], f8[:, ::1], i8, f8[::1], b1[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1],"
    " f8[:, ::1], i8, i8[::1], f8[:, ::1])",
    calls={"forward": _controller._forward},
)  # fmt: skip
def _tick(genomes, readings, hidden, scale, done, readings_out, motors, sms, commands, step,
          step_of, units):  # fmt: skip
    """One tick of every robot's brain: the MLP maps its readings to motor outputs
    (`robot_agent.controller`'s kernel; `units` (K, hidden) holds its hidden units), the sms
    vector is the readings followed by the outputs mapped to [0, 1], the commands the outputs
    times the robot's limits (zero once it is done), and every robot's step is `step`."""
    forward(genomes, readings, hidden, motors, units)
    n_in = readings.shape[1]
    for r in range(genomes.shape[0]):
        for j in range(n_in):
            readings_out[r, j] = readings[r, j]
            sms[r, j] = readings[r, j]
        m0 = motors[r, 0]
        m1 = motors[r, 1]
        sms[r, n_in] = m0 * 0.5 + 0.5
        sms[r, n_in + 1] = m1 * 0.5 + 0.5
        if done[r]:
            commands[r, 0] = 0.0
            commands[r, 1] = 0.0
        else:
            commands[r, 0] = m0 * scale[0]
            commands[r, 1] = m1 * scale[1]
        step_of[r] = step
