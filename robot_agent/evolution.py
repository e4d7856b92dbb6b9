"""The (1+1)-evolution strategy with the 1/5th success rule and restarts.

As in Bredeche, Haasdijk & Eiben (2009), the on-board ES of the paper's section 4: one parent,
one offspring per evaluation, ``offspring = parent + sigma * N(0, I)`` (isotropic Gaussian
mutation). The offspring replaces the parent when its fitness is strictly higher. The 1/5th
success rule: ``sigma *= 1.5`` on success, ``sigma *= 1.5 ** (-1/4)`` on failure (so sigma is
stable at a success rate of 1/5), clipped to [1e-4, 4]. After 30 evaluations in a row without
improvement the ES restarts: a new random genome ``N(0, 0.1 I)`` (variance 0.1) and
``sigma = 0.2`` (``restart_after = 0``: never). A fresh genome (the first one, or a restart)
is evaluated once and becomes the parent whatever its fitness.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class EvolutionConfig:
    init_variance: float = 0.1
    sigma_init: float = 0.2
    success_factor: float = 1.5
    failure_exponent: float = -0.25
    sigma_min: float = 1e-4
    sigma_max: float = 4.0
    restart_after: int = 30

    def __post_init__(self) -> None:
        if self.init_variance <= 0:
            raise ValueError(f"init_variance must be > 0, got {self.init_variance}")
        if not 0 < self.sigma_min <= self.sigma_init <= self.sigma_max:
            raise ValueError("need 0 < sigma_min <= sigma_init <= sigma_max")
        if self.success_factor <= 1:
            raise ValueError(f"success_factor must be > 1, got {self.success_factor}")
        if self.failure_exponent >= 0:
            raise ValueError(f"failure_exponent must be < 0, got {self.failure_exponent}")
        if self.restart_after < 0:
            raise ValueError(f"restart_after must be >= 0 (0: never), got {self.restart_after}")


class Outcome(enum.Enum):
    FIRST = "first"  # a fresh genome (initial or restart): it becomes the parent
    ACCEPTED = "accepted"  # the offspring beat the parent and replaced it
    REJECTED = "rejected"  # the parent stays


@dataclass(frozen=True)
class Told:
    """What `OnePlusOneES.tell` did, for the caller to log."""

    outcome: Outcome
    restarted: bool  # this rejection triggered a restart: the next ask is a fresh genome
    sigma: float  # the step size after the update
    parent_fitness: float
    failures: int  # evaluations in a row without improvement
    restarts: int  # restarts so far


class OnePlusOneES:
    """ask() -> genome to evaluate; tell(fitness) -> `Told`. Every draw uses `rng`."""

    def __init__(
        self, dim: int, rng: np.random.Generator, config: EvolutionConfig | None = None
    ) -> None:
        self.dim = dim
        self.rng = rng
        self.config = config or EvolutionConfig()
        self.parent: np.ndarray | None = None
        self.parent_fitness = -math.inf
        self.sigma = self.config.sigma_init
        self.failures = 0
        self.restarts = 0
        self.evaluations = 0
        self._candidate: np.ndarray | None = self._fresh()
        self._fresh_pending = True
        self._asked = False

    def ask(self) -> np.ndarray:
        """The genome to evaluate next (a fresh genome, or a mutated copy of the parent)."""
        if self._asked:
            raise RuntimeError("ask() called twice without tell()")
        if self._candidate is None:
            noise = self.rng.standard_normal(self.dim)
            self._candidate = self.parent + self.sigma * noise
        self._asked = True
        return self._candidate

    def tell(self, fitness: float) -> Told:
        """Report the fitness of the genome from the last `ask`."""
        if not self._asked:
            raise RuntimeError("tell() called before ask()")
        if not math.isfinite(fitness):
            raise ValueError(f"fitness must be finite, got {fitness}")
        self._asked = False
        self.evaluations += 1
        cfg = self.config
        restarted = False
        if self._fresh_pending:
            outcome = Outcome.FIRST
            self.parent, self.parent_fitness = self._candidate, float(fitness)
            self._fresh_pending = False
        elif fitness > self.parent_fitness:
            outcome = Outcome.ACCEPTED
            self.parent, self.parent_fitness = self._candidate, float(fitness)
            self.sigma = min(self.sigma * cfg.success_factor, cfg.sigma_max)
            self.failures = 0
        else:
            outcome = Outcome.REJECTED
            self.sigma = max(self.sigma * cfg.success_factor**cfg.failure_exponent, cfg.sigma_min)
            self.failures += 1
        self._candidate = None
        if cfg.restart_after and self.failures >= cfg.restart_after:
            restarted = True
            self.restarts += 1
            self.failures = 0
            self.sigma = cfg.sigma_init
            self._candidate = self._fresh()
            self._fresh_pending = True
        return Told(
            outcome, restarted, self.sigma, self.parent_fitness, self.failures, self.restarts
        )

    def rescore_parent(self, fitness: float) -> None:
        """Replace the parent's fitness (for fitnesses relative to a changing reference)."""
        if self.parent is None:
            raise RuntimeError("no parent to rescore")
        self.parent_fitness = float(fitness)

    @property
    def fresh_pending(self) -> bool:
        """Whether the pending (or next) candidate is a fresh genome, not an offspring."""
        return self._fresh_pending

    def _fresh(self) -> np.ndarray:
        return self.rng.normal(0.0, math.sqrt(self.config.init_variance), self.dim)

    # -- checkpointing ---------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly, including an asked, untold candidate."""
        return {
            "parent": None if self.parent is None else self.parent.tobytes(),
            "parent_fitness": self.parent_fitness,
            "sigma": self.sigma,
            "failures": self.failures,
            "restarts": self.restarts,
            "evaluations": self.evaluations,
            "candidate": None if self._candidate is None else self._candidate.tobytes(),
            "fresh_pending": self._fresh_pending,
            "asked": self._asked,
            "rng": self.rng.bit_generator.state,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        def arr(b: bytes | None) -> np.ndarray | None:
            return None if b is None else np.frombuffer(b, dtype=np.float64).copy()

        self.parent = arr(state["parent"])
        self.parent_fitness = float(state["parent_fitness"])
        self.sigma = float(state["sigma"])
        self.failures = int(state["failures"])
        self.restarts = int(state["restarts"])
        self.evaluations = int(state["evaluations"])
        self._candidate = arr(state["candidate"])
        self._fresh_pending = bool(state["fresh_pending"])
        self._asked = bool(state["asked"])
        self.rng.bit_generator.state = state["rng"]
