"""Which agent may host which robots: the grants of a secured deployment.

``python -m experiments secure`` writes them as ``agents.json`` beside the credentials it
issues (``{"robots_per_agent": K, "agents": {"agent-0": [0, ...], ...}}``), and the router's
access list lets each agent declare only the liveliness token that names exactly its robots.
A world server given the same file (``--grants``) checks every token again: one naming a
robot its agent was not granted is dropped and counted, never joined. Without grants (one
host, loopback) any agent may host any free robot.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from swarm_protocol.errors import ConfigError
from swarm_protocol.keys import check_id, check_robot_id


@dataclass(frozen=True)
class Grants:
    """agent id -> the robot ids its credentials cover."""

    agents: Mapping[str, tuple[int, ...]]
    robots_per_agent: int = 1

    def covers(self, agent_id: str, robot_ids: tuple[int, ...]) -> bool:
        granted = self.agents.get(agent_id)
        return granted is not None and set(robot_ids) <= set(granted)

    def to_json(self) -> str:
        agents = {a: list(r) for a, r in self.agents.items()}
        return json.dumps({"robots_per_agent": self.robots_per_agent, "agents": agents}, indent=2)

    @classmethod
    def load(cls, path: Path) -> Grants:
        """Read ``agents.json``; a missing or malformed file is a `ConfigError` naming it."""
        try:
            data = json.loads(Path(path).read_text())
            k = data["robots_per_agent"]
            agents = {
                check_id(a, "agent id"): tuple(check_robot_id(r) for r in robots)
                for a, robots in data["agents"].items()
            }
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                raise ValueError(f"robots_per_agent must be an integer >= 1, got {k!r}")
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such grants file") from None
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ConfigError(f"{path}: not a grants file ({exc})") from None
        owners: dict[int, str] = {}
        for a, robots in agents.items():
            for r in robots:
                if r in owners:
                    raise ConfigError(f"{path}: robot {r} is granted to {owners[r]} and {a}")
                owners[r] = a
        return cls(agents, k)
