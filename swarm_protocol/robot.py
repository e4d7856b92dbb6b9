"""The robot body: the numbers that give the act message its units.

Units are those of the Lehman & Stanley maze files: lengths in maze units, y axis down,
heading 0 = +x, a growing heading turns clockwise on screen. One step is one control tick.
The defaults follow DESIGN.md section 3: a disc of radius 8 (the robot radius of Lehman's
maze simulator) driven as in Roborobo by a translation in [-1, 1] units/step and a rotation
in [-20, 20] degrees/step.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RobotConfig:
    """The disc robot shared by the world (physics) and the agent (motor mapping)."""

    radius_units: float = 8.0
    max_translation_units: float = 1.0
    max_rotation_deg: float = 20.0

    def __post_init__(self) -> None:
        for name in ("radius_units", "max_translation_units", "max_rotation_deg"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
