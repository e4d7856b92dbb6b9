"""The fitness registry: name -> (Fitness class, its config class).

A new fitness is one module in this package defining a `Fitness` subclass and its frozen
config, plus one entry here. ``tests/robot_agent/test_fitness_contract.py`` checks every
entry against the contract.
"""

from __future__ import annotations

from robot_agent.fitness.base import Fitness, FitnessContext, TickView
from robot_agent.fitness.curiosity import CuriosityConfig, CuriosityFitness
from robot_agent.fitness.discovery import DiscoveryConfig, DiscoveryFitness
from robot_agent.fitness.displacement import DisplacementConfig, DisplacementFitness
from robot_agent.fitness.novelty import NoveltyConfig, NoveltyFitness

FITNESSES: dict[str, tuple[type[Fitness], type]] = {
    "curiosity": (CuriosityFitness, CuriosityConfig),
    "discovery": (DiscoveryFitness, DiscoveryConfig),
    "displacement": (DisplacementFitness, DisplacementConfig),
    "novelty": (NoveltyFitness, NoveltyConfig),
}

__all__ = ["FITNESSES", "Fitness", "FitnessContext", "TickView"]
