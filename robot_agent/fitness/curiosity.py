"""Curiosity: the entropy of the sensori-motor states of one evaluation.

Delarboulas, Schoenauer & Sebag (PPSN 2010), section 3.2: the stream ``X = {x_1 .. x_T}`` is
clustered (epsilon-means, epsilon = 0.2, C empty at the start of the evaluation) into states
``c_i`` visited ``n_i`` times, and ``F_c = - sum_i p_i log p_i`` with ``p_i = n_i / sum_j n_j``
(Eq. 1). With k-means (the paper's alternative) the k cluster sizes are the counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from robot_agent.clustering import KMeans
from robot_agent.entropy import _entropy, entropy
from robot_agent.fitness.base import Fitness, FitnessContext, TickView


@dataclass(frozen=True)
class CuriosityConfig:
    epsilon: float = 0.2
    clustering: Literal["epsilon", "kmeans"] = "epsilon"
    k: int = 100
    kmeans_iterations: int = 100

    def __post_init__(self) -> None:
        if self.epsilon <= 0:
            raise ValueError(f"epsilon must be > 0, got {self.epsilon}")
        if self.k < 1:
            raise ValueError(f"k must be >= 1, got {self.k}")


class CuriosityFitness(Fitness):
    name = "curiosity"

    def __init__(self, config: CuriosityConfig, context: FitnessContext, n: int) -> None:
        super().__init__(config, context, n)
        self._kmeans = config.clustering == "kmeans"
        self.observes_ticks = self._kmeans  # epsilon-means is fed by the batch's clusterer
        if self._kmeans:
            self.kmeans = KMeans(config.k, iterations=config.kmeans_iterations)
            self._stream = np.zeros((n, context.steps, context.sms_dim))
            self._t = np.zeros(n, dtype=np.int64)
        self._sms_count = [0] * n
        _entropy()  # compiled (or loaded) now, before the first evaluation ends

    def clustering_epsilon(self) -> float | None:
        return None if self._kmeans else self.config.epsilon

    def begin(self, row: int) -> None:
        if self._kmeans:
            self._t[row] = 0
        else:
            self.clusters.reset(row)

    def observe(self, tick: TickView) -> None:
        if self._kmeans:  # epsilon-means is fed by the batch's shared clusterer
            t = self._t
            self._stream[np.arange(self.n), np.minimum(t, self.context.steps - 1)] = tick.sms
            self._t += 1

    def score(self, row: int, *, end_xy: np.ndarray | None) -> float:
        if self._kmeans:
            _, counts = self.kmeans.fit(self._stream[row, : self._t[row]], self.context.rngs[row])
        else:
            _, counts = self.clusters.table(row)
        self._sms_count[row] = len(counts)
        return entropy(counts)

    def sms_count(self, row: int) -> int | None:
        return self._sms_count[row]
