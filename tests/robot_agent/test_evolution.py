"""The (1+1)-ES: initialisation, the 1/5th rule, strict replacement, restarts, order of calls."""

import math

import numpy as np
import pytest

from robot_agent.evolution import EvolutionConfig, OnePlusOneES, Outcome

UP, DOWN = 1.5, 1.5**-0.25


def _es(dim=112, seed=0, **kw):
    return OnePlusOneES(dim, np.random.default_rng(seed), EvolutionConfig(**kw))


def test_initial_genome_is_normal_with_variance_point_one():
    g = _es(dim=200_000).ask()
    assert abs(g.mean()) < 0.005
    assert g.var() == pytest.approx(0.1, rel=0.02)


def test_tell_before_ask_and_ask_twice_raise():
    es = _es()
    with pytest.raises(RuntimeError, match="before ask"):
        es.tell(1.0)
    es.ask()
    with pytest.raises(RuntimeError, match="twice"):
        es.ask()


def test_first_genome_becomes_the_parent_whatever_its_fitness():
    es = _es()
    g = es.ask()
    told = es.tell(-1e9)
    assert told.outcome is Outcome.FIRST
    assert np.array_equal(es.parent, g) and es.parent_fitness == -1e9
    assert es.sigma == 0.2


def test_success_multiplies_sigma_by_1_5_and_failure_by_1_5_to_minus_quarter():
    es = _es()
    es.ask()
    es.tell(0.0)
    child = es.ask()
    told = es.tell(1.0)
    assert told.outcome is Outcome.ACCEPTED and np.array_equal(es.parent, child)
    assert es.sigma == pytest.approx(0.2 * UP, rel=1e-15)
    es.ask()
    told = es.tell(0.5)
    assert told.outcome is Outcome.REJECTED
    assert es.sigma == pytest.approx(0.2 * UP * DOWN, rel=1e-15)


def test_offspring_worse_or_equal_keeps_parent():
    es = _es()
    es.ask()
    es.tell(1.0)
    parent = es.parent.copy()
    for f in (1.0, 0.99):  # equal is not better: strict improvement only
        es.ask()
        assert es.tell(f).outcome is Outcome.REJECTED
        assert np.array_equal(es.parent, parent)


def test_offspring_is_parent_plus_sigma_gaussian():
    es = _es(dim=100_000)
    es.ask()
    es.tell(0.0)
    child = es.ask()
    step = (child - es.parent) / es.sigma
    assert abs(step.mean()) < 0.01 and step.std() == pytest.approx(1.0, rel=0.01)


def test_restart_after_exactly_30_evaluations_without_improvement():
    es = _es()
    es.ask()
    es.tell(10.0)
    old_parent = es.parent.copy()
    for i in range(29):
        es.ask()
        told = es.tell(0.0)
        assert not told.restarted and told.failures == i + 1
    assert es.sigma == pytest.approx(0.2 * DOWN**29)
    es.ask()
    told = es.tell(0.0)
    assert told.restarted and told.restarts == 1 and told.failures == 0
    assert es.sigma == 0.2
    fresh = es.ask()
    assert es.fresh_pending
    assert es.tell(-5.0).outcome is Outcome.FIRST  # the fresh genome becomes the parent
    assert np.array_equal(es.parent, fresh) and not np.array_equal(fresh, old_parent)
    # a fresh draw, not a mutation of the old parent
    assert np.linalg.norm(fresh - old_parent) > 2.0


def test_restart_after_zero_never_restarts():
    es = _es(restart_after=0)
    es.ask()
    es.tell(10.0)
    parent = es.parent.copy()
    for _ in range(500):
        es.ask()
        told = es.tell(0.0)
        assert not told.restarted and told.restarts == 0
    assert told.failures == 500 and np.array_equal(es.parent, parent)
    assert es.sigma == 1e-4  # failures shrank sigma to its floor, and nothing reset it


def test_sigma_is_clipped():
    es = _es(sigma_init=3.9)
    es.ask()
    es.tell(0.0)
    for f in range(1, 5):
        es.ask()
        es.tell(float(f))
    assert es.sigma == 4.0
    es = _es(sigma_min=1e-4, sigma_init=1e-4, restart_after=1000)
    es.ask()
    es.tell(0.0)
    for _ in range(20):
        es.ask()
        es.tell(-1.0)
    assert es.sigma == 1e-4


def test_es_improves_a_112_dimensional_sphere_by_orders_of_magnitude():
    es = _es(seed=3)
    target = np.full(112, 1.0)
    first = None
    best = math.inf
    for _ in range(2000):
        g = es.ask()
        loss = float(((g - target) ** 2).sum())
        first = loss if first is None else first
        best = min(best, loss)
        es.tell(-loss)
    assert best < first / 100


def test_state_round_trip_continues_identically():
    a = _es(seed=9)
    for i in range(40):
        a.ask()
        a.tell(float(np.sin(i)))
    state = a.get_state()
    b = _es(seed=12345)
    b.set_state(state)
    for i in range(40, 80):
        ga, gb = a.ask(), b.ask()
        assert np.array_equal(ga, gb)
        assert a.tell(float(np.sin(i))) == b.tell(float(np.sin(i)))


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="sigma_min"):
        EvolutionConfig(sigma_min=1.0, sigma_init=0.2)
    with pytest.raises(ValueError, match="restart_after"):
        EvolutionConfig(restart_after=-1)
    with pytest.raises(ValueError, match="finite"):
        es = _es()
        es.ask()
        es.tell(float("nan"))
