import numpy as np
import pytest

from robot_agent.agent import SMS_DIM, FitnessConfig
from robot_agent.clustering import EpsilonMeans
from robot_agent.fitness import FITNESSES, FitnessContext, TickView
from robot_agent.fitness.base import ClusterView
from swarm_protocol.robot import RobotConfig


class Fed:
    """A fitness with its own clusterer, fed every tick as the agent batch would feed it."""

    def __init__(self, fitness, clusters):
        self.fitness, self._clusters = fitness, clusters

    def observe(self, tick):
        if self._clusters is not None:
            self._clusters.observe(tick.sms)
        self.fitness.observe(tick)

    def __getattr__(self, name):
        return getattr(self.fitness, name)


def make_fitness(name, n=3, steps=200, seed=0, **overrides):
    cls, cfg_cls = FITNESSES[name]
    cfg = cfg_cls(**overrides)
    rngs = [np.random.default_rng([seed, i]) for i in range(n)]
    ctx = FitnessContext(RobotConfig(), steps, SMS_DIM, rngs, FitnessConfig().max_clusters)
    fitness = cls(cfg, ctx, n)
    eps = fitness.clustering_epsilon()
    clusters = None
    if eps is not None:
        clusters = EpsilonMeans(eps, SMS_DIM, n_robots=n, max_clusters=ctx.max_clusters)
        fitness.clusters = ClusterView(clusters, np.arange(n))
    return Fed(fitness, clusters)


def synthetic_ticks(n, steps, seed):
    """A smooth, plausible sensori-motor stream for n robots."""
    rng = np.random.default_rng(seed)
    readings = np.clip(1 - np.abs(np.cumsum(rng.normal(0, 0.05, (steps, n, 8)), 0)), 0, 1)
    motors = np.tanh(np.cumsum(rng.normal(0, 0.1, (steps, n, 2)), 0))
    sms = np.concatenate([readings, (motors + 1) / 2], axis=2)
    trans = motors[..., 0] * np.clip(rng.normal(0.9, 0.1, (steps, n)), 0, 1)
    rot = motors[..., 1] * 20
    return [TickView(readings[t], motors[t], sms[t], trans[t], rot[t]) for t in range(steps)]


@pytest.fixture
def ticks():
    return synthetic_ticks
