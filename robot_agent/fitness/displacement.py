"""Displacement with obstacle avoidance: the Floreano & Mondada (1994) baseline.

Floreano & Mondada's navigation fitness, in Roborobo's translation/rotation form (DESIGN.md
section 3; Nolfi & Floreano 2000, "Evolutionary Robotics", ch. 4):

    F = 1/T * sum_t (|v_t| / v_max) * (1 - |w_t| / w_max) * min_i s_i(t)

with ``v_t`` the translation the robot actually achieved (after contacts, as the world reports
it), ``w_t`` its rotation and ``s_i(t)`` its IR readings (1 = nothing in range): fast, straight
and far from obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_agent.fitness.base import Fitness, FitnessContext, TickView
from swarm_protocol.compiled import kernel


@dataclass(frozen=True)
class DisplacementConfig:
    pass


class DisplacementFitness(Fitness):
    name = "displacement"

    def __init__(self, config: DisplacementConfig, context: FitnessContext, n: int) -> None:
        super().__init__(config, context, n)
        self._sum = np.zeros(n)
        self._ticks = np.zeros(n, dtype=np.int64)
        robot = context.robot
        self._inv = np.array([1.0 / robot.max_translation_units, 1.0 / robot.max_rotation_deg])
        self._observe = _observe()  # compiled (or loaded) now, before the first tick

    def begin(self, row: int) -> None:
        self._sum[row] = 0.0
        self._ticks[row] = 0

    def observe(self, tick: TickView) -> None:
        self._observe(
            np.ascontiguousarray(tick.readings), np.ascontiguousarray(tick.translation_units),
            np.ascontiguousarray(tick.rotation_deg), self._inv, self._sum, self._ticks,
        )  # fmt: skip

    def score(self, row: int, *, end_xy: np.ndarray | None) -> float:
        return float(self._sum[row] / max(1, self._ticks[row]))


@kernel("void(f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[::1], i8[::1])")
def _observe(readings, translation, rotation, inv, total, ticks):
    """One tick's term of every robot: (|v| / v_max) * (1 - |w| / w_max) * min_i s_i."""
    for r in range(readings.shape[0]):
        low = readings[r, 0]
        for j in range(1, readings.shape[1]):
            low = min(low, readings[r, j])
        speed = abs(translation[r]) * inv[0]
        straight = 1.0 - abs(rotation[r]) * inv[1]
        total[r] += speed * straight * low
        ticks[r] += 1
