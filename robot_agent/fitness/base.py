"""The contract every fitness fulfils, for a group of robots of one batch.

A fitness is vectorised over the robots of its group: `observe` is called every tick with
arrays for all of them (so it must be numpy over the group, not a Python loop), while the
per-evaluation calls (`begin`, `score`, `baseline`, `conclude`) take one robot's row.

Timing: tick t's `TickView` holds the readings the robot acted on at t, its motor outputs,
its sensori-motor vector, and the translation and rotation the world reports it achieved
during t. An evaluation of T ticks is observed T times, then scored.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np

from swarm_protocol.robot import RobotConfig


class TickView(NamedTuple):
    """One tick of a fitness group's robots (a named tuple: one is made every tick)."""

    readings: np.ndarray  # (n, 8) IR readings in [0, 1] the controller acted on
    motors: np.ndarray  # (n, 2) controller outputs in [-1, 1] (translation, rotation)
    sms: np.ndarray  # (n, d) the sensori-motor vector: readings, then motors in [0, 1]
    translation_units: np.ndarray  # (n,) translation achieved (after contacts)
    rotation_deg: np.ndarray  # (n,) rotation achieved

    def rows(self, sl: slice | np.ndarray) -> TickView:
        return TickView(
            self.readings[sl],
            self.motors[sl],
            self.sms[sl],
            self.translation_units[sl],
            self.rotation_deg[sl],
        )


class ClusterView:
    """A fitness group's rows of the batch's shared epsilon-means clusterer.

    The batch feeds every clustering robot's sensori-motor vector to one `EpsilonMeans` each
    tick (one set of numpy calls for curiosity and discovery together); a fitness only loads,
    resets and reads its own robots' tables.
    """

    def __init__(self, clusters: Any, rows: np.ndarray) -> None:
        self.clusters = clusters
        self.rows = rows  # group row -> clusterer row

    def reset(self, row: int) -> None:
        self.clusters.reset(int(self.rows[row]))

    def load(self, row: int, centroids: np.ndarray, counts: np.ndarray) -> None:
        self.clusters.load(int(self.rows[row]), centroids, counts)

    def table(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        return self.clusters.table(int(self.rows[row]))


@dataclass(frozen=True)
class FitnessContext:
    """What a fitness may know about its robots: their bodies, budget, and random streams."""

    robot: RobotConfig
    steps: int  # T, ticks per evaluation
    sms_dim: int
    rngs: list[np.random.Generator]  # one per robot of the group (not the ES's stream)
    max_clusters: int = 1024


class Fitness(ABC):
    """One fitness for a group of ``n`` robots."""

    name: ClassVar[str]
    #: This fitness needs the world to send the robot its own position (only novelty does).
    uses_position: ClassVar[bool] = False
    #: False: `observe` does nothing, and the batch does not call it (saves its slicing of the
    #: tick's arrays, every tick). A fitness may set it per instance in its ``__init__``.
    observes_ticks: bool = True

    def __init__(self, config: Any, context: FitnessContext, n: int) -> None:
        self.config = config
        self.context = context
        self.n = n

    def clustering_epsilon(self) -> float | None:
        """The epsilon of the online sms clusterer this fitness needs, or None.

        A fitness that returns an epsilon gets `clusters` (a `ClusterView`) attached before
        its first evaluation; the batch observes every tick's sms vector for it.
        """
        return None

    clusters: ClusterView

    def begin(self, row: int) -> None:
        """An evaluation of robot `row` starts (nothing to do by default)."""
        return None

    @abstractmethod
    def observe(self, tick: TickView) -> None:
        """One tick for every robot of the group (arrays of length n)."""

    @abstractmethod
    def score(self, row: int, *, end_xy: np.ndarray | None) -> float:
        """The fitness of robot `row`'s evaluation that just ended (end_xy: its end point)."""

    def baseline(self, row: int, parent_fitness: float) -> float:
        """What the offspring must beat: by default the parent's stored fitness."""
        return parent_fitness

    def conclude(self, row: int, *, accepted: bool, fresh: bool, restarted: bool) -> None:
        """The ES decided: the offspring was `accepted` (or was a `fresh` genome), and the
        ES `restarted` (its next genome is fresh). Nothing to do by default."""
        return None

    def sms_count(self, row: int) -> int | None:
        """Sensori-motor states of the last evaluation, for fitnesses that cluster."""
        return None

    def inherited_states(self, row: int) -> int:
        """How many of the states in the robot's table after its last evaluation came with
        the table it started from (they come first); the others are new."""
        return 0

    def get_state(self, row: int) -> dict[str, Any]:
        return {}

    def set_state(self, row: int, state: dict[str, Any]) -> None:
        """Restore what `get_state` returned (nothing, by default)."""
        return None
