"""The whole configuration of an experiment, one TOML table per component.

``[run]`` (seed, evaluations, steps, protocol), ``[robot]``, ``[world]`` (arena, mode, with
``[world.sensors]`` and ``[world.physics]``), ``[controller]``, ``[evolution]``, ``[fitness]``
(with one sub-table per fitness), ``[metrics]``. Any model number of DESIGN.md section 3 can be
overridden by name; an unknown table or key is an error that names it. `to_toml` writes the
resolved config, so ``--config DIR/config.toml`` reruns a run.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from observer.metrics import MetricsConfig
from robot_agent.agent import AgentConfig, FitnessConfig
from robot_agent.controller import ControllerConfig
from robot_agent.evolution import EvolutionConfig
from swarm_protocol.config import RunConfig, build, load_toml, to_dict
from swarm_protocol.errors import ConfigError
from swarm_protocol.robot import RobotConfig
from world_server.config import WorldConfig


@dataclass(frozen=True)
class ExperimentConfig:
    run: RunConfig = field(default_factory=RunConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    evolution: EvolutionConfig = field(default_factory=EvolutionConfig)
    fitness: FitnessConfig = field(default_factory=FitnessConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)

    def agent(self) -> AgentConfig:
        return AgentConfig(
            self.run.evaluations, self.run.steps, self.controller, self.evolution, self.fitness
        )

    def replace(self, section: str, **changes: Any) -> ExperimentConfig:
        """A copy with some keys of one table changed (values are checked again)."""
        current = to_dict(getattr(self, section))
        current.update({k: v for k, v in changes.items() if v is not None})
        new = build(type(getattr(self, section)), current, where="command line", table=(section,))
        return dataclasses.replace(self, **{section: new})


def load_config(
    path: str | Path | None, *, extra_sections: tuple[str, ...] = ()
) -> tuple[ExperimentConfig, dict[str, Any]]:
    """The config from a TOML file (defaults without one), and its non-model tables.

    `extra_sections` are tables another layer owns (``[meta]`` of a run directory's
    config.toml, ``[experiment]``, ``[swarm]``); they are returned as they are.
    """
    data = {} if path is None else load_toml(path)
    where = str(path) if path is not None else "defaults"
    extras = {k: data.pop(k) for k in list(data) if k in extra_sections}
    return build(ExperimentConfig, data, where=where), extras


def to_toml(config: ExperimentConfig, **extra_tables: dict[str, Any]) -> str:
    data = to_dict(config)
    data.update({k: v for k, v in extra_tables.items() if v})
    return tomli_w.dumps(data)


__all__ = ["ConfigError", "ExperimentConfig", "load_config", "to_toml"]
