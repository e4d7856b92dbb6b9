"""What a sender keeps for the observer until the observer says it is written.

The world keeps the traces it published, each agent the reports of its robots. A restarted
observer announces itself and gets all of them again; the observer's `ObserverProgress`
("robot r: evaluations 0..n-1 written") releases them. So an observer may be down for as long
as memory allows without losing a row. A bound keeps a sender whose observer never comes back
from growing without end: past it the oldest item is evicted and counted.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Generic, TypeVar

T = TypeVar("T")


class Pending(Generic[T]):
    """Items keyed by (robot id, evaluation), in the order they were added."""

    def __init__(self, limit: int) -> None:
        if limit < 1:
            raise ValueError(f"limit must be >= 1, got {limit}")
        self.limit = limit
        self.evicted = 0  # items dropped unacknowledged because the bound was reached
        self._items: dict[tuple[int, int], T] = {}

    def add(self, robot_id: int, evaluation: int, item: T) -> bool:
        """Keep `item` until acknowledged; returns False if that evicted the oldest one."""
        key = (int(robot_id), int(evaluation))
        self._items.pop(key, None)  # a re-done evaluation replaces its earlier item
        self._items[key] = item
        if len(self._items) <= self.limit:
            return True
        del self._items[next(iter(self._items))]
        self.evicted += 1
        return False

    def acknowledge(self, rows: Mapping[int, int]) -> int:
        """Release every item of robot r with evaluation < rows[r]; returns how many."""
        done = [k for k in self._items if k[1] < rows.get(k[0], 0)]
        for k in done:
            del self._items[k]
        return len(done)

    def of(self, robot_id: int) -> list[T]:
        return [v for (r, _), v in self._items.items() if r == robot_id]

    def __iter__(self) -> Iterator[tuple[int, int, T]]:
        for (r, e), v in list(self._items.items()):
            yield r, e, v

    def __len__(self) -> int:
        return len(self._items)
