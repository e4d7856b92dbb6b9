"""What a sender keeps for the observer, and when it sends it again.

The world keeps every trace it publishes, each agent every report of its robots, in a
`Pending` store, until the observer's `ObserverProgress` says they are written. They go
again:

- all of them, to an observer that appears (a restarted one, or one that was away);
- those left unconfirmed past their wait (`Pending.overdue`: lost on the way, most likely),
  while an observer is there. One that is away gets everything when it comes back, so a long
  absence costs no periodic bursts.

The observers are counted, not flagged: a restarted observer's liveliness token may appear
before its old one is gone. No zenoh here: a node feeds the liveliness and progress it
receives in, and publishes what comes out.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Generic, TypeVar

from swarm_protocol.pending import Pending

T = TypeVar("T")


class Outbox(Generic[T]):
    def __init__(self, limit: int, **pending: float) -> None:
        self.pending: Pending[T] = Pending(limit, **pending)
        self.observers = 0

    def add(self, robot_id: int, evaluation: int, item: T, now: float) -> bool:
        """Keep a sent item; False if the bound evicted the oldest unacknowledged one."""
        return self.pending.add(robot_id, evaluation, item, now)

    def observer_came(self) -> list[tuple[int, int, T]]:
        """An observer's token appeared: everything it has not acknowledged, to send again."""
        self.observers += 1
        return list(self.pending)

    def observer_went(self) -> None:
        self.observers = max(self.observers - 1, 0)

    def acknowledge(self, rows: Mapping[int, int]) -> None:
        self.pending.acknowledge(rows)

    def overdue(self, now: float) -> list[tuple[int, int, T]]:
        """What to send again now: overdue items, if an observer is there to get them."""
        return self.pending.overdue(now) if self.observers else []

    def of(self, robot_id: int) -> list[T]:
        return self.pending.of(robot_id)

    def __len__(self) -> int:
        return len(self.pending)
