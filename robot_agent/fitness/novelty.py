"""Novelty: Lehman & Stanley's (2008) novelty search, with the end point as behaviour.

The behaviour of an individual is where its evaluation ends, ``b = (x, y)`` (the privilege the
paper points out: the robot must know its position). Its novelty is the mean Euclidean
distance to its k = 15 nearest neighbours among the archive and the parent:

    rho(b) = 1/k * sum_{i=1..k} dist(b, mu_i)

(fewer than k points: the mean over all; an empty archive: the behaviour is archived, novelty
0, as Lehman's ``ARCHIVE_SEED_AMOUNT``). An individual enters the archive when its novelty
exceeds a threshold that adapts as in Lehman's novelty-search-cpp (``noveltyset.h``,
``add_pending``): initial threshold 6.0 (its maze experiment), ``*= 0.95`` (floor 0.25) after
10 generations without an addition, ``*= 1.2`` when more than 4 were added in one generation.
Lehman's generation is a population of 250 offspring; a (1+1)-ES has none, so a generation
here is ``generation_length`` evaluations. The parent's novelty is recomputed against the
archive and the offspring when they are compared, as Lehman re-evaluates his population's
novelty against the current archive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_agent.fitness.base import Fitness, FitnessContext, TickView
from swarm_protocol.compiled import kernel


@dataclass(frozen=True)
class NoveltyConfig:
    k: int = 15
    threshold: float = 6.0
    floor: float = 0.25
    generation_length: int = 10
    lower_after: int = 10
    lower_factor: float = 0.95
    raise_above: int = 4
    raise_factor: float = 1.2

    def __post_init__(self) -> None:
        if self.k < 1 or self.generation_length < 1 or self.lower_after < 1:
            raise ValueError("k, generation_length and lower_after must be >= 1")
        if not 0 < self.floor <= self.threshold:
            raise ValueError("need 0 < floor <= threshold")


class NoveltyArchive:
    """One robot's archive of behaviours and its adaptive threshold."""

    def __init__(self, config: NoveltyConfig) -> None:
        self.config = config
        self.points = np.zeros((0, 2))
        self.threshold = config.threshold
        self.timeout = 0  # generations in a row without an addition
        self.added_this_generation = 0
        self.evaluations = 0

    def novelty(self, b: np.ndarray, others: np.ndarray) -> float:
        """rho(b): the mean distance to the k nearest of the archive and `others`."""
        ref = np.concatenate([self.points, others.reshape(-1, 2)])
        if len(ref) == 0:
            return 0.0
        return _knn_mean()(ref, np.ascontiguousarray(b, dtype=np.float64), self.config.k)

    def offer(self, b: np.ndarray, novelty: float) -> bool:
        """Archive `b` if novel enough; close a generation every generation_length offers."""
        added = len(self.points) == 0 or novelty > self.threshold
        if added:
            self.points = np.vstack([self.points, b.reshape(1, 2)])
            self.added_this_generation += 1
        self.evaluations += 1
        if self.evaluations % self.config.generation_length == 0:
            self._end_generation()
        return added

    def _end_generation(self) -> None:
        cfg = self.config
        self.timeout = self.timeout + 1 if self.added_this_generation == 0 else 0
        if self.timeout == cfg.lower_after:
            self.threshold = max(self.threshold * cfg.lower_factor, cfg.floor)
            self.timeout = 0
        if self.added_this_generation > cfg.raise_above:
            self.threshold *= cfg.raise_factor
        self.added_this_generation = 0

    def get_state(self) -> dict[str, Any]:
        return {
            "points": self.points.astype("<f8").tobytes(),
            "threshold": self.threshold,
            "timeout": self.timeout,
            "added": self.added_this_generation,
            "evaluations": self.evaluations,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self.points = np.frombuffer(state["points"], dtype="<f8").reshape(-1, 2).copy()
        self.threshold = float(state["threshold"])
        self.timeout = int(state["timeout"])
        self.added_this_generation = int(state["added"])
        self.evaluations = int(state["evaluations"])


class NoveltyFitness(Fitness):
    name = "novelty"
    uses_position = True

    def __init__(self, config: NoveltyConfig, context: FitnessContext, n: int) -> None:
        super().__init__(config, context, n)
        self.archives = [NoveltyArchive(config) for _ in range(n)]
        _knn_mean()  # compiled (or loaded) now, before the first evaluation ends
        self.parent_b: list[np.ndarray | None] = [None] * n
        self._last_b: list[np.ndarray | None] = [None] * n

    observes_ticks = False

    def observe(self, tick: TickView) -> None:
        pass  # only the end point matters

    def score(self, row: int, *, end_xy: np.ndarray | None) -> float:
        if end_xy is None or not np.all(np.isfinite(end_xy)):
            raise ValueError("the novelty fitness needs the robot's end position")
        b = np.asarray(end_xy, dtype=float).reshape(2)
        parent = self.parent_b[row]
        others = np.zeros((0, 2)) if parent is None else parent
        archive = self.archives[row]
        rho = archive.novelty(b, others)
        archive.offer(b, rho)
        self._last_b[row] = b
        return rho

    def baseline(self, row: int, parent_fitness: float) -> float:
        parent, child = self.parent_b[row], self._last_b[row]
        if parent is None or child is None:
            return parent_fitness
        return self.archives[row].novelty(parent, child)

    def conclude(self, row: int, *, accepted: bool, fresh: bool, restarted: bool) -> None:
        if accepted or fresh:
            self.parent_b[row] = self._last_b[row]

    def get_state(self, row: int) -> dict[str, Any]:
        parent = self.parent_b[row]
        return {
            "archive": self.archives[row].get_state(),
            "parent": None if parent is None else parent.astype("<f8").tobytes(),
        }

    def set_state(self, row: int, state: dict[str, Any]) -> None:
        self.archives[row].set_state(state["archive"])
        p = state["parent"]
        self.parent_b[row] = None if p is None else np.frombuffer(p, dtype="<f8").copy()


@kernel("f8(f8[:, ::1], f8[::1], i8)")
def _knn_mean(points, b, k):
    """The mean Euclidean distance from `b` to its `k` nearest `points` (all, if fewer): the
    k smallest distances found one by one, summed from the nearest."""
    n = points.shape[0]
    d = np.empty(n)
    for i in range(n):
        dx, dy = points[i, 0] - b[0], points[i, 1] - b[1]
        d[i] = np.sqrt(dx * dx + dy * dy)
    k = min(k, n)
    total = 0.0
    for m in range(k):  # a partial selection sort: k is small (15)
        best = m
        for i in range(m + 1, n):
            if d[i] < d[best]:
                best = i
        d[m], d[best] = d[best], d[m]
        total += d[m]
    return total / k
