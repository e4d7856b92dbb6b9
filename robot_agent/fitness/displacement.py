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

    def begin(self, row: int) -> None:
        self._sum[row] = 0.0
        self._ticks[row] = 0

    def observe(self, tick: TickView) -> None:
        speed = np.abs(tick.translation_units) * self._inv[0]
        straight = 1.0 - np.abs(tick.rotation_deg) * self._inv[1]
        self._sum += speed * straight * tick.readings.min(axis=1)
        self._ticks += 1

    def score(self, row: int, *, end_xy: np.ndarray | None) -> float:
        return float(self._sum[row] / max(1, self._ticks[row]))
