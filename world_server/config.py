"""The world's settings, apart from the code that uses them: an agent process reads the run's
config (`experiments.config`) without importing pymunk, the world's stepping code or its
kernels, which it never runs (issue 14: an agent loads only what it needs; pymunk with cffi
costs a process about 1.6 MB of private memory, 200 MB over the soak's 128 agents).
`world_server.world` and `world_server.physics` import these names from here."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from swarm_protocol.config import DEFAULT_ARENA
from world_server.sensors import SensorConfig

Mode = Literal["isolated", "shared"]


@dataclass(frozen=True)
class PhysicsConfig:
    """pymunk settings. A robot may overlap a wall by ``collision_slop_units`` at rest, by a few
    hundredths of a unit for a step when pushed across an acute corner, and by a few tenths
    when another robot shoves it into a wall (shared arena)."""

    collision_slop_units: float = 0.01
    solver_iterations: int = 10
    settle_steps_isolated: int = 2
    settle_steps_shared: int = 3
    # "slide": pymunk resolves a contact, a robot pushed into a wall slides along it;
    # "stop": as in Roborobo, a move that would overlap a wall (or, in a shared arena, another
    # robot where it stands) is undone and the robot stays where it was (`World.step`)
    contact: Literal["slide", "stop"] = "slide"

    def __post_init__(self) -> None:
        if self.contact not in ("slide", "stop"):
            raise ValueError(f"contact must be 'slide' or 'stop', got {self.contact!r}")
        if not 0 < self.collision_slop_units < 1:
            raise ValueError(
                f"collision_slop_units must be in (0, 1), got {self.collision_slop_units}"
            )
        if self.solver_iterations < 1:
            raise ValueError(f"solver_iterations must be >= 1, got {self.solver_iterations}")
        if min(self.settle_steps_isolated, self.settle_steps_shared) < 1:
            raise ValueError("settle steps must be >= 1")


@dataclass(frozen=True)
class WorldConfig:
    """``arena`` is a packaged name (medium, hard) or the path of an arena JSON file."""

    arena: str = DEFAULT_ARENA
    mode: Mode = "isolated"
    sensors: SensorConfig = field(default_factory=SensorConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
