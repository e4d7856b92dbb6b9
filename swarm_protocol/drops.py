"""Messages a process drops: counted by kind, each kind logged once.

A message that does not decode, breaks the wire contract or cannot be used (DESIGN.md
section 5) never crashes a node: it is dropped here. The counts travel in the world's
status and the observer's ``summary.json``.
"""

from __future__ import annotations

import logging

from swarm_protocol.errors import MessageError


class Drops:
    """Dropped messages by kind; the first of each kind is logged on `log` as a warning."""

    def __init__(self, log: logging.Logger) -> None:
        self.log = log
        self.counts: dict[str, int] = {}

    def add(self, err: MessageError) -> None:
        first = err.kind not in self.counts
        self.counts[err.kind] = self.counts.get(err.kind, 0) + 1
        if first:
            self.log.warning(
                "dropping a bad message (%s); further ones of this kind are counted silently: %s",
                err.kind,
                err.detail,
            )
