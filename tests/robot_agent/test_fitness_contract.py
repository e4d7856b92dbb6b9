"""Every fitness of the registry honours the contract; then each one's own equation."""

import math
import pkgutil

import numpy as np
import pytest

import robot_agent.fitness as fitness_pkg
from robot_agent.clustering import epsilon_means
from robot_agent.entropy import entropy
from robot_agent.fitness import FITNESSES, TickView
from robot_agent.fitness.novelty import NoveltyArchive, NoveltyConfig
from tests.robot_agent.conftest import make_fitness, synthetic_ticks

NAMES = sorted(FITNESSES)


def test_one_registry_entry_per_module_file():
    modules = {m.name for m in pkgutil.iter_modules(fitness_pkg.__path__)} - {"base"}
    assert modules == set(FITNESSES)
    for name, (cls, _) in FITNESSES.items():
        assert cls.name == name and cls.__module__ == f"robot_agent.fitness.{name}"


def _evaluate(name, seed, n=3, steps=200):
    f = make_fitness(name, n=n, steps=steps, seed=seed)
    for row in range(n):
        f.begin(row)
    for tick in synthetic_ticks(n, steps, seed):
        f.observe(tick)
    end = np.random.default_rng(seed).uniform(10, 100, (n, 2))
    return [f.score(row, end_xy=end[row]) for row in range(n)]


@pytest.mark.parametrize("name", NAMES)
def test_contract_finite_and_reproducible(name):
    a, b = _evaluate(name, 1), _evaluate(name, 1)
    assert all(math.isfinite(v) for v in a)
    assert a == b  # same seed, same score


def _evaluation(f, ticks, end, *, accepted):
    """One evaluation of every robot of `f`: its scores and baselines."""
    for row in range(f.n):
        f.begin(row)
    for tick in ticks:
        f.observe(tick)
    scores = [f.score(row, end_xy=end[row]) for row in range(f.n)]
    baselines = [f.baseline(row, 0.5) for row in range(f.n)]
    for row in range(f.n):
        f.conclude(row, accepted=accepted, fresh=False, restarted=False)
    return scores, baselines


@pytest.mark.parametrize("name", NAMES)
def test_contract_state_round_trip_resumes_the_same_behaviour(name):
    """A fitness's state, through bytes (as a checkpoint holds it) into a fresh fitness, gives
    the same scores and baselines over the next evaluations as the original: a field that
    `get_state` leaves out shows as a difference."""
    from swarm_protocol import codec

    rng = np.random.default_rng(3)
    ends = rng.uniform(10, 100, (4, 3, 2))
    f = make_fitness(name, seed=1)
    for e in range(2):  # some history: tables, archives, parents
        _evaluation(f, synthetic_ticks(3, 200, 10 + e), ends[e], accepted=e == 0)
    g = make_fitness(name, seed=99)  # a fresh fitness, another random stream
    for row in range(3):
        g.set_state(row, codec.unpackb(codec.packb(f.get_state(row))))
        # the batch restores each robot's own random stream beside the fitness state
        g.context.rngs[row].bit_generator.state = f.context.rngs[row].bit_generator.state
    for e in (2, 3):
        ticks = synthetic_ticks(3, 200, 10 + e)
        assert _evaluation(g, ticks, ends[e], accepted=True) == _evaluation(
            f, ticks, ends[e], accepted=True
        )


def test_the_round_trip_test_sees_a_field_left_out(monkeypatch):
    """Its control: a discovery state without its table resumes differently."""
    from robot_agent.fitness.discovery import DiscoveryFitness

    original = DiscoveryFitness.get_state

    def without_table(self, row):
        state = original(self, row)
        state["table"] = self._empty().to_bytes()
        return state

    monkeypatch.setattr(DiscoveryFitness, "get_state", without_table)
    with pytest.raises(AssertionError):
        test_contract_state_round_trip_resumes_the_same_behaviour("discovery")


def test_scores_vary_with_the_behaviour():
    for name in ("curiosity", "discovery", "displacement"):
        assert _evaluate(name, 1) != _evaluate(name, 2)


def test_curiosity_is_the_entropy_of_this_evaluation_clusters():
    f = make_fitness("curiosity", n=2, steps=300)
    ticks = synthetic_ticks(2, 300, 3)
    for _evaluation in range(2):  # C is empty at the start of every evaluation
        for row in range(2):
            f.begin(row)
        for tick in ticks:
            f.observe(tick)
        for row in range(2):
            stream = np.array([t.sms[row] for t in ticks])
            _, counts, _ = epsilon_means(stream, 0.2)
            assert f.score(row, end_xy=None) == entropy(counts)
            assert f.sms_count(row) == len(counts)


def test_curiosity_with_kmeans():
    f = make_fitness("curiosity", n=1, steps=300, clustering="kmeans", k=8)
    f.begin(0)
    for tick in synthetic_ticks(1, 300, 4):
        f.observe(tick)
    score = f.score(0, end_xy=None)
    assert 0 < score <= math.log(8) and f.sms_count(0) <= 8


def _discovery_round(f, ticks, *, accepted, fresh=False, restarted=False):
    f.begin(0)
    for tick in ticks:
        f.observe(tick)
    score = f.score(0, end_xy=None)
    f.conclude(0, accepted=accepted, fresh=fresh, restarted=restarted)
    return score


def test_discovery_accumulates_the_lineage_table():
    f = make_fitness("discovery", n=1, steps=200)
    ticks = synthetic_ticks(1, 200, 6)
    first = _discovery_round(f, ticks, accepted=False, fresh=True)
    assert f.tables[0].total == 200
    assert f.baseline(0, -1.0) == 0.0  # the first evaluation started from an empty table
    _discovery_round(f, ticks, accepted=True)
    assert f.tables[0].total == 400  # accepted: the updated table is the lineage's
    assert f.baseline(0, first) == pytest.approx(first)  # started from the parent's table
    _discovery_round(f, synthetic_ticks(1, 200, 7), accepted=False)
    assert f.tables[0].total == 400  # rejected: the lineage's table is unchanged
    _discovery_round(f, ticks, accepted=False, restarted=True)
    assert f.tables[0].total == 0  # a restart is a new lineage


def test_discovery_robot_mode_keeps_every_evaluation():
    f = make_fitness("discovery", n=1, steps=100, inherit="robot")
    for seed in range(3):
        _discovery_round(f, synthetic_ticks(1, 100, seed), accepted=False)
    assert f.tables[0].total == 300


def test_discovery_score_is_the_entropy_of_inherited_plus_new_visits():
    f = make_fitness("discovery", n=1, steps=150)
    a, b = synthetic_ticks(1, 150, 8), synthetic_ticks(1, 150, 9)
    _discovery_round(f, a, accepted=True, fresh=True)
    second = _discovery_round(f, b, accepted=True)
    both = np.array([t.sms[0] for t in a + b])
    _, counts, _ = epsilon_means(both, 0.4)
    assert second == pytest.approx(entropy(counts), abs=1e-12)


def test_displacement_hand_computed():
    f = make_fitness("displacement", n=3, steps=10)
    for row in range(3):
        f.begin(row)
    readings = np.ones((3, 8))
    readings[2, 4] = 0.5
    for _ in range(10):
        f.observe(
            TickView(
                readings,
                np.zeros((3, 2)),
                np.zeros((3, 10)),
                np.array([1.0, 1.0, -0.5]),
                np.array([0.0, 20.0, 10.0]),
            )
        )
    assert f.score(0, end_xy=None) == pytest.approx(1.0)  # full speed, straight, clear
    assert f.score(1, end_xy=None) == pytest.approx(0.0)  # turning at full rate
    assert f.score(2, end_xy=None) == pytest.approx(0.5 * 0.5 * 0.5)


def test_novelty_mean_distance_to_k_nearest():
    f = make_fitness("novelty", n=1, k=2, threshold=1e9)
    assert f.score(0, end_xy=np.array([0.0, 0.0])) == 0.0  # empty archive: seeded
    f.conclude(0, accepted=False, fresh=True, restarted=False)
    arch = f.archives[0]
    arch.points = np.array([[0.0, 0.0], [3.0, 4.0], [30.0, 40.0]])
    # reference set: archive + the parent at (0, 0); the two nearest of (0, 5) are (3, 4)
    # at sqrt(10) and (0, 0) at 5
    rho = f.score(0, end_xy=np.array([0.0, 5.0]))
    assert rho == pytest.approx((np.sqrt(10.0) + 5.0) / 2, rel=1e-15)
    # the parent (0, 0) against the archive and the offspring: itself archived (0) and 5
    assert f.baseline(0, 0.0) == pytest.approx(2.5)


def test_novelty_threshold_adapts_as_in_lehmans_code():
    cfg = NoveltyConfig(threshold=6.0, generation_length=10)
    arch = NoveltyArchive(cfg)
    arch.offer(np.zeros(2), 0.0)  # seeds the archive
    for _ in range(9):
        arch.offer(np.zeros(2), 0.0)  # below threshold
    assert arch.threshold == 6.0  # generation 1 had an addition (the seed)
    for _ in range(10 * 10):  # 10 generations without an addition
        arch.offer(np.zeros(2), 1.0)
    assert arch.threshold == pytest.approx(6.0 * 0.95)
    for _ in range(10):  # a generation where every offer is novel: more than 4 added
        arch.offer(np.zeros(2), 100.0)
    assert arch.threshold == pytest.approx(6.0 * 0.95 * 1.2)
    low = NoveltyArchive(
        NoveltyConfig(threshold=0.26, floor=0.25, generation_length=1, lower_after=1)
    )
    low.offer(np.zeros(2), 0.0)
    for _ in range(5):
        low.offer(np.zeros(2), 0.0)
    assert low.threshold == 0.25  # never below the floor


def test_novelty_needs_a_position():
    f = make_fitness("novelty", n=1)
    with pytest.raises(ValueError, match="position"):
        f.score(0, end_xy=None)


def test_swarm_sharing_counts_every_visit_once_however_often_tables_travel():
    a = make_fitness("discovery", n=1, steps=100, inherit="swarm")
    b = make_fitness("discovery", n=1, steps=100, inherit="swarm")
    for round_ in range(6):
        for f, seed in ((a, round_), (b, 100 + round_)):
            _discovery_round(f, synthetic_ticks(1, 100, seed), accepted=False)
        a.absorb(0, 1, b.shared_table(0))  # exchange after every evaluation
        b.absorb(0, 0, a.shared_table(0))
    assert a.own[0].total == b.own[0].total == 600  # each robot's own visits
    a.begin(0)
    b.begin(0)
    assert a.tables[0].total == b.tables[0].total == 1200  # the swarm's: every visit once
    assert a.baseline(0, 0.0) == pytest.approx(a.tables[0].entropy())
