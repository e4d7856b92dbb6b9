"""Discovery: the cumulative entropy of the sensori-motor states visited along generations.

Delarboulas, Schoenauer & Sebag (PPSN 2010), section 3.2: "the epsilon-means algorithm uses the
set of sms c_i visited by ancestors, where n_i stands for the total number of visits paid to
state c_i along the generations, to initialize C; C is updated from the current trajectory,
incrementing the counters of visited states and possibly adding new sensori-motor states".
``F_d`` is the entropy (Eq. 1) of the updated table; epsilon = 0.4.

Inheritance (``inherit``):

- ``lineage``: an evaluation starts from the lineage's table; when the ES accepts the
  offspring (or a fresh genome is evaluated) its updated table becomes the lineage's. A
  restart begins a new lineage, with an empty table (the new genome has no ancestors).
- ``robot``: the table of every individual this robot evaluated, accepted or not.
- ``swarm``: the robot's table merged with the tables other robots publish (the networked
  node does the exchange; here the table only has to accept merges, see `absorb`).

The offspring must beat the entropy of the table it started from (`baseline`): it is kept
when its visits raise the cumulative entropy. Under ``lineage`` this is exactly the parent's
fitness; under ``robot`` and ``swarm`` the parent's stored value would be stale, since the
table kept growing after the parent's evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from robot_agent.fitness.base import Fitness, FitnessContext, TickView
from robot_agent.sms_table import SmsTable

Inherit = Literal["lineage", "robot", "swarm"]


@dataclass(frozen=True)
class DiscoveryConfig:
    epsilon: float = 0.4
    inherit: Inherit = "lineage"
    share_every: int = 5  # swarm: evaluations between two publications of the table

    def __post_init__(self) -> None:
        if self.epsilon <= 0:
            raise ValueError(f"epsilon must be > 0, got {self.epsilon}")
        if self.share_every < 1:
            raise ValueError(f"share_every must be >= 1, got {self.share_every}")


class DiscoveryFitness(Fitness):
    name = "discovery"

    def __init__(self, config: DiscoveryConfig, context: FitnessContext, n: int) -> None:
        super().__init__(config, context, n)
        self.tables = [SmsTable(config.epsilon, context.sms_dim) for _ in range(n)]
        self._start_entropy = [0.0] * n
        self._sms_count = [0] * n

    def clustering_epsilon(self) -> float | None:
        return self.config.epsilon

    def begin(self, row: int) -> None:
        table = self.tables[row]
        self.clusters.load(row, table.centroids, table.counts)
        self._start_entropy[row] = table.entropy()

    def observe(self, tick: TickView) -> None:
        pass  # the batch's shared clusterer updates this robot's table every tick

    def score(self, row: int, *, end_xy: np.ndarray | None) -> float:
        cents, counts = self.clusters.table(row)
        self._sms_count[row] = len(counts)
        return SmsTable(self.config.epsilon, self.context.sms_dim, cents, counts).entropy()

    def baseline(self, row: int, parent_fitness: float) -> float:
        return self._start_entropy[row]

    def conclude(self, row: int, *, accepted: bool, fresh: bool, restarted: bool) -> None:
        cents, counts = self.clusters.table(row)
        updated = SmsTable(self.config.epsilon, self.context.sms_dim, cents, counts)
        if self.config.inherit == "lineage":
            if accepted or fresh:
                self.tables[row] = updated
            if restarted:
                self.tables[row] = SmsTable(self.config.epsilon, self.context.sms_dim)
        else:
            self.tables[row] = updated

    def absorb(self, row: int, other: SmsTable) -> None:
        """Merge another robot's table into this robot's (inheritance ``swarm``)."""
        self.tables[row] = self.tables[row].merge(other, max_clusters=self.context.max_clusters)

    def sms_count(self, row: int) -> int | None:
        return self._sms_count[row]

    def get_state(self, row: int) -> dict[str, Any]:
        return {"table": self.tables[row].to_bytes()}

    def set_state(self, row: int, state: dict[str, Any]) -> None:
        self.tables[row] = SmsTable.from_bytes(state["table"])
