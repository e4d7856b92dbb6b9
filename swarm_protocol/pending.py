"""What a sender keeps for the observer until the observer says it is written.

The world keeps the traces it published, each agent the reports of its robots. A restarted
observer announces itself and gets all of them again; the observer's `ObserverProgress`
("robot r: evaluations 0..n-1 written") releases them. So an observer may be down for as long
as memory allows without losing a row. A message lost on the way (a congested link drops it)
is sent again: an item still unacknowledged ``resend_after_s`` after it was sent is `overdue`,
and each later wait doubles, up to ``resend_max_s``, so an observer that is slow rather than
deaf is not flooded. A bound keeps a sender whose observer never comes back from growing
without end: past it the oldest item is evicted and counted.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Generic, TypeVar

T = TypeVar("T")

#: The observer acknowledges every second what it wrote, and writes a row within
#: milliseconds of its two halves: an item unacknowledged this long was most likely lost.
RESEND_AFTER_S = 5.0
RESEND_MAX_S = 60.0


class Pending(Generic[T]):
    """Items keyed by (robot id, evaluation), in the order they were added."""

    def __init__(
        self,
        limit: int,
        *,
        resend_after_s: float = RESEND_AFTER_S,
        resend_max_s: float = RESEND_MAX_S,
    ) -> None:
        if limit < 1:
            raise ValueError(f"limit must be >= 1, got {limit}")
        if not 0 < resend_after_s <= resend_max_s:
            raise ValueError(
                f"need 0 < resend_after_s <= resend_max_s, got {resend_after_s}, {resend_max_s}"
            )
        self.limit = limit
        self.resend_after_s, self.resend_max_s = resend_after_s, resend_max_s
        self.evicted = 0  # items dropped unacknowledged because the bound was reached
        # key -> [item, when it is next overdue, the wait after that]
        self._items: dict[tuple[int, int], list] = {}

    def add(self, robot_id: int, evaluation: int, item: T, now: float) -> bool:
        """Keep `item`, sent at `now`, until acknowledged; returns False if that evicted the
        oldest one."""
        key = (int(robot_id), int(evaluation))
        self._items.pop(key, None)  # a re-done evaluation replaces its earlier item
        self._items[key] = [item, now + self.resend_after_s, self.resend_after_s]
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

    def overdue(self, now: float) -> list[tuple[int, int, T]]:
        """The items to send again at `now`: unacknowledged past their wait, which doubles."""
        due = []
        for key, entry in self._items.items():
            if entry[1] <= now:
                wait = min(2.0 * entry[2], self.resend_max_s)
                entry[1], entry[2] = now + wait, wait
                due.append((key[0], key[1], entry[0]))
        return due

    def of(self, robot_id: int) -> list[T]:
        return [v[0] for (r, _), v in self._items.items() if r == robot_id]

    def __iter__(self) -> Iterator[tuple[int, int, T]]:
        for (r, e), v in list(self._items.items()):
            yield r, e, v[0]

    def __len__(self) -> int:
        return len(self._items)
