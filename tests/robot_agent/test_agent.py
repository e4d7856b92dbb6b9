"""The agent batch: same seed same history, batching-invariance, checkpoints, budgets."""

import numpy as np
import pytest

from robot_agent.agent import AgentBatch, AgentConfig, robot_seed
from swarm_protocol import codec
from swarm_protocol.messages import Sense
from world_server.world import World

FITS = ["curiosity", "discovery", "displacement", "novelty"]


def run(
    robot_ids,
    fitnesses,
    seed=0,
    *,
    evaluations=4,
    steps=120,
    arena="hard",
    stop_after=None,
    agent=None,
    world=None,
    start_tick=0,
):
    """Drive a batch with an isolated World under protocol paper; returns reports, agent."""
    cfg = AgentConfig(evaluations=evaluations, steps=steps)
    agent = agent or AgentBatch(
        robot_ids, fitnesses, [robot_seed(seed, r) for r in robot_ids], config=cfg
    )
    if world is None:
        world = World(arena)
        world.add_robots(len(robot_ids))
    k = len(robot_ids)
    sense = Sense(
        start_tick, agent.robot_ids, world.sense(), np.zeros(k), np.zeros(k), world.xy.copy()
    )
    reports = []
    tick = start_tick
    while True:
        act, reps = agent.act(sense)
        reports += reps
        if stop_after is not None and any(r.evaluation == stop_after for r in reps):
            return reports, agent, world, sense
        assert agent.finished is bool(act.done.all())  # the flag the runner stops on
        if act.done.all():
            return reports, agent, world, sense
        res = world.step(act.commands)
        tick += 1
        xy = res.xy.copy()
        ends = act.step == steps - 1
        readings = res.readings
        if ends.any():
            world.reset(np.flatnonzero(ends))
            readings = world.sense()
        sense = Sense(tick, agent.robot_ids, readings, res.translation_units, res.rotation_deg, xy)


def key(reports):
    return [(r.robot_id, r.evaluation, r.fitness, r.sigma, r.outcome, r.sms_count) for r in reports]


def test_same_seed_same_history_other_seed_other_history():
    a, _, _, _ = run([0, 1], ["curiosity", "displacement"], seed=1)
    b, _, _, _ = run([0, 1], ["curiosity", "displacement"], seed=1)
    c, _, _, _ = run([0, 1], ["curiosity", "displacement"], seed=2)
    assert key(a) == key(b)
    assert key(a) != key(c)
    assert len(a) == 8 and [r.evaluation for r in a if r.robot_id == 0] == [0, 1, 2, 3]


@pytest.mark.parametrize("fitness", FITS)
def test_a_robot_evolves_the_same_alone_or_in_a_batch(fitness):
    batch_fits = FITS * 2
    together, _, _, _ = run(list(range(8)), batch_fits, seed=4, evaluations=3)
    k = batch_fits.index(fitness)
    alone, _, _, _ = run([k], [fitness], seed=4, evaluations=3)
    assert key([r for r in together if r.robot_id == k]) == key(alone)


def test_resumed_from_a_checkpoint_a_robot_repeats_its_future_exactly():
    ids = [0, 1, 2, 3]
    full, _, _, _ = run(ids, FITS, seed=7, evaluations=20, steps=60)
    head, agent, world, sense = run(ids, FITS, seed=7, evaluations=20, steps=60, stop_after=7)
    states = [agent.get_state(row) for row in range(4)]
    fresh = AgentBatch(
        ids, FITS, [robot_seed(123, r) for r in ids], config=AgentConfig(evaluations=20, steps=60)
    )
    for row, state in enumerate(states):
        fresh.set_state(row, state)
    tail, _, _, _ = _continue(fresh, world, sense, 60)
    assert key(head) + key(tail) == key(full)
    assert {r.evaluation for r in tail} == set(range(8, 20))


def test_a_finished_run_given_a_larger_budget_continues_as_if_never_stopped():
    """A sweep's final stage continues stage 1's runs: a robot checkpointed at the end of
    an 8-evaluation budget, resumed in a batch of 20, repeats the 20-evaluation run."""
    ids = [0, 1, 2, 3]
    full, _, _, _ = run(ids, FITS, seed=5, evaluations=20, steps=60)
    head, agent, world, sense = run(ids, FITS, seed=5, evaluations=8, steps=60)
    assert {r.evaluation for r in head} == set(range(8))
    states = [agent.get_state(row) for row in range(4)]
    assert all(codec.unpackb(st)["done"] for st in states)
    longer = AgentBatch(
        ids, FITS, [robot_seed(99, r) for r in ids], config=AgentConfig(evaluations=20, steps=60)
    )
    for row, state in enumerate(states):
        longer.set_state(row, state)
    assert not longer.done.any() and not longer.finished
    tail, _, _, _ = _continue(longer, world, sense, 60)
    assert key(head) + key(tail) == key(full)
    # and a budget already spent stays done
    same = AgentBatch(
        ids, FITS, [robot_seed(99, r) for r in ids], config=AgentConfig(evaluations=8, steps=60)
    )
    for row, state in enumerate(states):
        same.set_state(row, state)
    assert same.done.all() and same.finished
    # one robot's budget spent, the other's not: the batch is not finished
    mixed = AgentBatch(
        ids[:2], FITS[:2], [robot_seed(99, r) for r in ids[:2]],
        config=AgentConfig(evaluations=8, steps=60),
    )  # fmt: skip
    mixed.set_state(0, states[0])
    assert mixed.done.tolist() == [True, False] and not mixed.finished


def test_a_discovery_checkpoint_from_before_swarm_inheritance_resumes_exactly():
    """Checkpoints written before inheritance swarm existed hold only the table; a lineage
    run resumed from one repeats its future exactly (paper runs were resumed this way)."""
    ids = [0]
    full, _, _, _ = run(ids, ["discovery"], seed=3, evaluations=12, steps=60)
    head, agent, world, sense = run(
        ids, ["discovery"], seed=3, evaluations=12, steps=60, stop_after=5
    )
    state = codec.unpackb(agent.get_state(0))
    state["fitness"] = {"table": state["fitness"]["table"]}  # the old checkpoint layout
    state = codec.packb(state)
    fresh = AgentBatch(
        ids, ["discovery"], [robot_seed(9, 0)], config=AgentConfig(evaluations=12, steps=60)
    )
    fresh.set_state(0, state)
    tail, _, _, _ = _continue(fresh, world, sense, 60)
    assert key(head) + key(tail) == key(full)


def _continue(agent, world, sense, steps):
    """Hand the restored agent the very sense that ended evaluation 7, then carry on."""
    reports = []
    tick = sense.tick
    while True:
        act, reps = agent.act(sense)
        reports += reps
        if act.done.all():
            return reports, agent, world, sense
        res = world.step(act.commands)
        tick += 1
        readings = res.readings
        ends = act.step == steps - 1
        if ends.any():
            world.reset(np.flatnonzero(ends))
            readings = world.sense()
        sense = Sense(
            tick, agent.robot_ids, readings, res.translation_units, res.rotation_deg, res.xy.copy()
        )


def test_checkpoint_of_another_robot_is_refused():
    a = AgentBatch([0], ["curiosity"], [robot_seed(0, 0)])
    b = AgentBatch([1], ["curiosity"], [robot_seed(0, 1)])
    with pytest.raises(ValueError, match="checkpoint of robot 0"):
        b.set_state(0, a.get_state(0))


def test_commands_stay_within_the_robot_limits_and_stop_when_done():
    agent = AgentBatch(
        [0, 1],
        ["displacement", "curiosity"],
        [robot_seed(0, 0), robot_seed(0, 1)],
        config=AgentConfig(evaluations=1, steps=5),
    )
    rng = np.random.default_rng(0)
    for tick in range(7):
        act, reports = agent.act(Sense(tick, (0, 1), rng.random((2, 8)), np.zeros(2), np.zeros(2)))
        assert np.all(np.abs(act.commands[:, 0]) <= 1.0)
        assert np.all(np.abs(act.commands[:, 1]) <= 20.0)
        assert agent.finished is (tick >= 5)
        if tick == 5:
            assert len(reports) == 2 and act.done.all()
            assert np.all(act.commands == 0)


def test_unknown_fitness_and_mismatched_sense_are_errors():
    with pytest.raises(ValueError, match="unknown fitness"):
        AgentBatch([0], ["boredom"], [robot_seed(0, 0)])
    agent = AgentBatch([0], ["curiosity"], [robot_seed(0, 0)])
    with pytest.raises(ValueError, match="hosts"):
        agent.act(Sense(0, (5,), np.ones((1, 8)), np.zeros(1), np.zeros(1)))


@pytest.mark.processes
def test_every_kernel_is_compiled_when_the_batch_is_made_never_during_a_tick():
    """In a fresh process: numba compiles (or loads from its cache) while the agents and the
    world are made, and not once while they tick."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from numba.core import event\n"
        "from robot_agent.agent import AgentBatch, AgentConfig, robot_seed\n"
        "from world_server.loop import WorldLoop\n"
        "from world_server.world import World\n"
        "f = ['curiosity', 'discovery', 'displacement', 'novelty']\n"
        "b = AgentBatch(list(range(4)), f, [robot_seed(0, r) for r in range(4)],\n"
        "               config=AgentConfig(2, 30))\n"
        "loop = WorldLoop(World('hard'), steps=30, protocol='paper', goal_radius_units=20.0)\n"
        "slots = loop.add((0, 1, 2, 3))\n"
        "class Count(event.Listener):\n"
        "    n = 0\n"
        "    def on_start(self, e): Count.n += 1\n"
        "    def on_end(self, e): pass\n"
        "with event.install_listener('numba:compile', Count()):\n"
        "    sense = loop.sense(slots, b.robot_ids, tick=0, position=True)\n"
        "    for t in range(70):\n"
        "        act, _ = b.act(sense)\n"
        "        loop.take_act(slots, act)\n"
        "        loop.step()\n"
        "        sense = loop.sense(slots, b.robot_ids, tick=loop.tick, position=True)\n"
        "print(Count.n, int(b.evaluation.min()))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    assert out.stdout.split() == ["0", "2"]  # no compilation; both evaluations of each done


def test_the_batch_hands_ticks_to_every_fitness_that_observes_them():
    """Fitnesses whose `observe` does nothing are skipped; the others see every tick."""
    from robot_agent.agent import FitnessConfig
    from robot_agent.fitness.curiosity import CuriosityConfig

    fit = FitnessConfig(curiosity=CuriosityConfig(clustering="kmeans", k=8))
    cfg = AgentConfig(evaluations=1, steps=60, fitness=fit)
    ids = [0, 1, 2, 3]
    agent = AgentBatch(ids, FITS, [robot_seed(0, r) for r in ids], config=cfg)
    observed = {g.name for g in agent._observers}
    assert observed == {"curiosity", "displacement"}  # k-means curiosity keeps its own stream
    reports, agent, _, _ = run(ids, FITS, agent=agent, evaluations=1, steps=60)
    kmeans = next(g.fitness for g in agent.groups if g.name == "curiosity")
    assert kmeans._t.tolist() == [60]
    by_fit = {FITS[r.robot_id]: r for r in reports}
    assert by_fit["curiosity"].sms_count > 1 and by_fit["curiosity"].fitness > 0
    assert by_fit["displacement"].fitness > 0


def _lockstep(agents_and_feeds, ticks, steps=30):
    """Step each (agent, feed, copy) through the same world motion: the agent is handed
    feed(readings) and acts with ``copy``; returns every tick's acts, per agent, as
    (commands, evaluation, step, done) copies."""
    world = World("hard")
    world.add_robots(2)
    out = [[] for _ in agents_and_feeds]
    readings = world.sense()
    for tick in range(ticks):
        for (agent, feed, copy), acts in zip(agents_and_feeds, out, strict=True):
            sense = Sense(tick, agent.robot_ids, feed(readings), np.zeros(2), np.zeros(2))
            act, _ = agent.act(sense, copy=copy)
            acts.append(tuple(np.array(a) for a in act[2:6]))
        res = world.step(act.commands)
        readings = res.readings
        if (act.step == steps - 1).any():
            world.reset(np.flatnonzero(act.step == steps - 1))
            readings = world.sense()
    return out


def _pair(seed=3, steps=30):
    cfg = AgentConfig(evaluations=3, steps=steps)
    return AgentBatch([0, 1], ["curiosity", "displacement"], [robot_seed(seed, r) for r in (0, 1)],
                      config=cfg)  # fmt: skip


def test_an_act_without_copies_is_the_same_act_in_the_batchs_own_arrays():
    copied, own = _pair(), _pair()
    same = lambda r: r  # noqa: E731
    a, b = _lockstep([(copied, same, True), (own, same, False)], ticks=75)
    for x, y in zip(a, b, strict=True):  # 75 ticks: two evaluation ends
        assert all(np.array_equal(u, v) for u, v in zip(x, y, strict=True))
    sense = Sense(75, own.robot_ids, np.full((2, 8), 0.5), np.zeros(2), np.zeros(2))
    act, _ = own.act(sense, copy=False)
    assert act.commands is own._commands and act.evaluation is own.evaluation
    assert act.done is own.done
    act, _ = copied.act(sense)
    assert not np.shares_memory(act.commands, copied._commands)
    assert not np.shares_memory(act.evaluation, copied.evaluation)


@pytest.mark.parametrize(
    "feed",
    [
        lambda r: np.asfortranarray(r),
        lambda r: np.repeat(r, 2, axis=1)[:, ::2],  # a strided view
        lambda r: np.frombuffer(r.tobytes()).reshape(r.shape),  # read-only
    ],
    ids=["fortran-order", "strided", "read-only"],
)
def test_readings_of_any_layout_give_the_act_of_c_contiguous_ones(feed):
    """The tick kernel takes only C-contiguous writable float64; others are copied first."""
    reference, other = _pair(), _pair()
    a, b = _lockstep([(reference, np.ascontiguousarray, True), (other, feed, True)], ticks=40)
    assert all(
        np.array_equal(u, v) for x, y in zip(a, b, strict=True) for u, v in zip(x, y, strict=True)
    )
    assert np.array_equal(reference.clusters.counts, other.clusters.counts)
