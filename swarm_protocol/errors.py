"""The project's own errors, raised at the boundaries (files, messages, configs)."""


class SwarmError(Exception):
    """Base class of every error curiosity-swarm raises on purpose."""


class ConfigError(SwarmError, ValueError):
    """A configuration file or value is malformed; the message names the key and the file."""


class ArenaError(SwarmError, ValueError):
    """An arena file is malformed; the message names the file and what is wrong."""


class MessageError(SwarmError, ValueError):
    """A message does not decode or breaks the wire contract. `kind` groups drops for counting."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail
