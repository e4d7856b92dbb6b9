"""The discovery table: sensori-motor states (centroids) and their cumulative visit counts.

It is what the discovery fitness inherits along a lineage (the paper's section 3.2: "the
epsilon-means algorithm uses the set of sms c_i visited by ancestors, where n_i stands for the
total number of visits paid to state c_i along the generations, to initialize C"), and what
robots of a swarm share. It serialises to msgpack bytes and merges with another table.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgpack
import numpy as np

from robot_agent.clustering import distances
from robot_agent.entropy import entropy

_FORMAT = 1


@dataclass
class SmsTable:
    """``centroids`` (p, d) float64 and ``counts`` (p,) int64, clustered at ``epsilon``."""

    epsilon: float
    dim: int
    centroids: np.ndarray = field(default=None)  # type: ignore[assignment]
    counts: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.centroids is None:
            self.centroids = np.zeros((0, self.dim))
        if self.counts is None:
            self.counts = np.zeros(0, dtype=np.int64)
        self.centroids = np.asarray(self.centroids, dtype=np.float64).reshape(-1, self.dim)
        self.counts = np.asarray(self.counts, dtype=np.int64).reshape(-1)
        if len(self.centroids) != len(self.counts):
            raise ValueError("centroids and counts differ in length")
        if not np.isfinite(self.centroids).all() or (self.counts < 0).any():
            raise ValueError("centroids must be finite and counts non-negative")

    def __len__(self) -> int:
        return len(self.counts)

    @property
    def total(self) -> int:
        return int(self.counts.sum())

    def entropy(self) -> float:
        return entropy(self.counts)

    def copy(self) -> SmsTable:
        return SmsTable(self.epsilon, self.dim, self.centroids.copy(), self.counts.copy())

    def merge(self, other: SmsTable, *, max_clusters: int | None = None) -> SmsTable:
        """A new table: `other`'s centroids within epsilon of one of ours add their counts to
        the nearest; the others are appended (and can absorb later ones). Total count is
        conserved; past `max_clusters`, a centroid is counted in its nearest instead."""
        if other.dim != self.dim:
            raise ValueError(f"cannot merge tables of dimension {self.dim} and {other.dim}")
        cents = list(self.centroids)
        counts = list(self.counts)
        for c, n in zip(other.centroids, other.counts, strict=True):
            if cents:
                dist = distances(c, np.array(cents))
                j = int(dist.argmin())
                full = max_clusters is not None and len(cents) >= max_clusters
                if dist[j] <= self.epsilon or full:
                    counts[j] += int(n)
                    continue
            cents.append(c.copy())
            counts.append(int(n))
        return SmsTable(
            self.epsilon,
            self.dim,
            np.array(cents).reshape(-1, self.dim),
            np.array(counts, dtype=np.int64),
        )

    def to_bytes(self) -> bytes:
        return msgpack.packb(
            {
                "format": _FORMAT,
                "epsilon": self.epsilon,
                "dim": self.dim,
                "centroids": self.centroids.astype("<f8").tobytes(),
                "counts": self.counts.astype("<i8").tobytes(),
            }
        )

    @classmethod
    def from_bytes(cls, data: bytes) -> SmsTable:
        """Decode `to_bytes` output; anything else raises ValueError."""
        try:
            obj = msgpack.unpackb(data)
            if not isinstance(obj, dict) or obj.get("format") != _FORMAT:
                raise ValueError("not an sms table")
            dim = int(obj["dim"])
            cents = np.frombuffer(obj["centroids"], dtype="<f8").astype(np.float64)
            counts = np.frombuffer(obj["counts"], dtype="<i8").astype(np.int64)
            if dim < 1 or cents.size != dim * counts.size:
                raise ValueError("inconsistent sms table shape")
            return cls(float(obj["epsilon"]), dim, cents.reshape(-1, dim), counts)
        except (
            msgpack.ExtraData,
            msgpack.FormatError,
            msgpack.StackError,
            KeyError,
            TypeError,
            ValueError,
            UnicodeDecodeError,
        ) as exc:
            raise ValueError(f"bad sms table: {exc}") from None
