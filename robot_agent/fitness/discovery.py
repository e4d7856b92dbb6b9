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
- ``swarm``: the robot's own visits merged with the latest own-visits table every other
  robot published (the networked node does the exchange, see `absorb` and `shared_table`);
  a robot publishes only its own visits, so no visit is counted twice however often tables
  travel.

The offspring must beat the entropy of the table it started from (`baseline`): it is kept
when its visits raise the cumulative entropy. Under ``lineage`` this is exactly the parent's
fitness; under ``robot`` and ``swarm`` the parent's stored value would be stale, since the
table kept growing after the parent's evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from robot_agent.entropy import _entropy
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
        self.tables = [self._empty() for _ in range(n)]  # the table an evaluation starts from
        # inheritance swarm: each robot's own visits, and the latest own-visits table of every
        # other robot; the working table is their merge, so no visit is ever counted twice
        self.own = [self._empty() for _ in range(n)]
        self.received: list[dict[int, SmsTable]] = [{} for _ in range(n)]
        self._start_entropy = [0.0] * n
        self._start_counts = [np.zeros(0, dtype=np.int64) for _ in range(n)]
        self._sms_count = [0] * n
        _entropy()  # compiled (or loaded) now, before the first evaluation ends

    def _empty(self) -> SmsTable:
        return SmsTable(self.config.epsilon, self.context.sms_dim)

    def clustering_epsilon(self) -> float | None:
        return self.config.epsilon

    def begin(self, row: int) -> None:
        if self.config.inherit == "swarm":
            table = self.own[row]
            for source in sorted(self.received[row]):
                table = table.merge(
                    self.received[row][source], max_clusters=self.context.max_clusters
                )
            self.tables[row] = table
        table = self.tables[row]
        self.clusters.load(row, table.centroids, table.counts)
        self._start_entropy[row] = table.entropy()
        self._start_counts[row] = table.counts.copy()

    observes_ticks = False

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
        elif self.config.inherit == "robot":
            self.tables[row] = updated
        else:  # swarm: keep this evaluation's own visits (centroids never move, so the
            # updated table extends the one the evaluation started from, index by index)
            start = self._start_counts[row]
            added = updated.counts.copy()
            added[: len(start)] -= start
            keep = added > 0
            delta = SmsTable(
                self.config.epsilon, self.context.sms_dim, updated.centroids[keep], added[keep]
            )
            self.own[row] = self.own[row].merge(delta, max_clusters=self.context.max_clusters)
            self.tables[row] = updated

    def absorb(self, row: int, source: int, other: SmsTable) -> None:
        """Keep robot `source`'s latest own-visits table (inheritance ``swarm``); it joins this
        robot's working table at its next evaluation."""
        self.received[row][int(source)] = other

    def shared_table(self, row: int) -> SmsTable:
        """What this robot publishes for the others: its own visits only."""
        return self.own[row]

    def sms_count(self, row: int) -> int | None:
        return self._sms_count[row]

    def inherited_states(self, row: int) -> int:
        return len(self._start_counts[row])

    def get_state(self, row: int) -> dict[str, Any]:
        return {
            "table": self.tables[row].to_bytes(),
            "own": self.own[row].to_bytes(),
            "received": {str(s): t.to_bytes() for s, t in self.received[row].items()},
        }

    def set_state(self, row: int, state: dict[str, Any]) -> None:
        """Restore `get_state`'s dict. Checkpoints written before inheritance ``swarm`` existed
        hold only ``table``; they resume with no own or received visits (lineage and robot
        inheritance never use them)."""
        self.tables[row] = SmsTable.from_bytes(state["table"])
        own = state.get("own")
        self.own[row] = self._empty() if own is None else SmsTable.from_bytes(own)
        received = state.get("received", {})
        self.received[row] = {int(s): SmsTable.from_bytes(t) for s, t in received.items()}
