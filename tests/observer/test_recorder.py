"""The Rerun recording, read back with rerun.chunk.RrdReader: its blueprint, its entities (those
the README lists), rays where the world sensed, sms points as the agent assigned them."""

import numpy as np
import pytest

from observer.recorder import SERIES, Recorder, RunRecording
from robot_agent.agent import AgentBatch, AgentConfig, robot_seed
from robot_agent.clustering import epsilon_labels
from swarm_protocol.messages import Sense, SmsTrace
from tests import rrd
from world_server.arena import load_arena
from world_server.world import World


def _recorder(path, **kw):
    arena = load_arena("hard")
    return arena, Recorder(path, arena, arena.grid(8), **kw)


def test_a_recording_opens_with_its_blueprint(tmp_path):
    path = tmp_path / "r.rrd"
    _, rec = _recorder(path)
    rec.close()
    views = {(v["class"], v["origin"]): v["name"] for v in rrd.views(path)}
    assert views[("2D", "arena")] == "Arena"
    for s in SERIES:  # one plot a quantity, every robot in it
        assert ("TimeSeries", s) in views
    assert views[("TextLog", "events")] == "Events"
    assert ("BarChart", "clusters") in views and ("Tensor", "clusters") in views
    # the arena's column: at least half of the width, and the whole height
    (shares,) = rrd.column_shares(path)
    assert shares[0] / sum(shares) >= 0.5


def test_the_entities_and_archetypes_are_those_the_readme_lists(tmp_path):
    listed = rrd.readme_entities()
    swarm = tmp_path / "swarm.rrd"
    arena, rec = _recorder(swarm)
    xy = np.array([[50.0, 200.0], [120.0, 300.0]])
    heading = np.array([0.3, -1.2])
    readings = np.full((2, 8), 0.5)
    for tick in (0, 10, 20):
        rec.log_poses(tick, (3, 5), xy + tick, heading, readings)
    for r in (3, 5):
        rec.log_evaluation(
            robot_id=r, evaluation=0, tick=19, fitness=1.5, sigma=0.2, sms_count=4, restarts=0
        )
    rec.log_sms(
        robot_id=3, evaluation=0, tick=19, path_xy=xy.repeat(2, axis=0),
        clusters=np.array([0, 1, 1, 2]), centroids=np.zeros((3, 10)),
        counts=np.array([5, 2, 1]), inherited=1,
    )  # fmt: skip
    rec.add_visits(np.array([1, 2, 3]))
    rec.log_heatmap(20)
    rec.log_event("agent-3 joined", tick=0)
    rec.close()
    run_dir = tmp_path / "run-00"
    run_dir.mkdir()
    run = RunRecording(run_dir, arena, arena.grid(8), run=0, steps=4)
    run.evaluation(
        evaluation=0, fitness=1.0, sigma=0.1, sms_count=2, restarts=0, cells=np.array([4]),
        path_xy=xy.repeat(2, axis=0), sms=None,
    )  # fmt: skip
    sms = SmsTrace(0, 1, np.array([0, 0, 1, 0], np.uint16), np.zeros((2, 10)), np.array([3, 1]), 0)
    run.evaluation(
        evaluation=1, fitness=2.0, sigma=0.1, sms_count=2, restarts=0, cells=np.array([4]),
        path_xy=xy.repeat(2, axis=0), sms=sms,
    )  # fmt: skip
    run.close()
    best = rrd.points(run.path, "arena/best")
    assert len(best) == 2 and best[1][1].tolist() == [0, 0, 1, 0]  # each new best, by cluster
    seen = {}
    for path in (swarm, run.path):
        for entity, kinds in rrd.archetypes(path).items():
            seen.setdefault(entity, set()).update(kinds)
    for entity, kinds in seen.items():
        pattern = [p for p in listed if rrd.matches(p, entity)]
        assert pattern, f"{entity} is not in the README's list"
        assert kinds == listed[pattern[0]], (entity, kinds, listed[pattern[0]])
    for pattern in listed:  # and everything listed is in a recording
        assert any(rrd.matches(pattern, e) for e in seen), pattern


def test_rays_stop_where_the_world_sensed_a_wall(tmp_path):
    world = World(load_arena("hard"), mode="isolated")  # rays see walls only
    walls = np.array(world.arena.walls, dtype=float)

    def to_walls(p):
        a, b = walls[:, :2], walls[:, 2:]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
        return np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1))

    # robots clear of the walls (more than a radius), near enough for rays to reach them
    radius = world.robot.radius_units
    grid = [np.array([x, y]) for x in range(20, 190, 17) for y in range(20, 195, 17)]
    spots = [p for p in grid if radius + 1 < to_walls(p) < radius + 20][:6]
    for _ in spots:
        world.add_robot(start_slot=0)
    world.place(np.arange(len(spots)), np.array(spots, float), np.linspace(-3, 3, len(spots)))
    readings = world.sense()
    assert (readings < 1).sum() >= 6 and (readings == 1).sum() >= 6
    _, rec = _recorder(tmp_path / "r.rrd", robot=world.robot, sensors=world.sensor_config)
    seg = rec.rays(world.xy, world.heading_rad, readings)
    rec.close()
    for i in range(len(spots)):
        for k in range(8):
            start, end = seg[i, k]
            # every ray leaves from the rim
            assert np.linalg.norm(start - world.xy[i]) == pytest.approx(radius, abs=1e-9)
            if readings[i, k] < 1:  # it stops on a wall
                assert to_walls(end) < 1e-6
            else:  # it reaches its full range, with no wall before
                assert np.linalg.norm(end - start) == pytest.approx(32.0, abs=1e-9)
                assert to_walls(end) > 1e-6


def _run_agent(fitnesses, steps, evaluations, seed=4):
    k = len(fitnesses)
    agent = AgentBatch(
        list(range(k)), fitnesses, [robot_seed(seed, r) for r in range(k)],
        config=AgentConfig(evaluations=evaluations, steps=steps), record_sms_every=2,
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    sms, traces = [], []
    for tick in range(steps * evaluations + 1):
        readings = rng.uniform(0.0, 1.0, (k, 8)) ** 3  # a stream with repeats and novelties
        sense = Sense(tick, tuple(range(k)), readings, np.zeros(k), np.zeros(k))
        act, _ = agent.act(sense)
        sms.append(agent._sms.copy())  # this tick's sensori-motor vectors
        traces.extend(agent.sms_traces)
        agent.sms_traces.clear()
        if act.done.all():
            break
    return np.array(sms), traces


def test_recorded_sms_are_the_agents_own_assignment_step_by_step(tmp_path):
    steps, evaluations = 60, 5
    sms, traces = _run_agent(["curiosity", "discovery"], steps, evaluations)
    # evaluations 0, 2 and 4 of each robot, and only those
    assert sorted((t.robot_id, t.evaluation) for t in traces) == [
        (r, e) for r in (0, 1) for e in (0, 2, 4)
    ]
    for t in traces:
        stream = sms[t.evaluation * steps : (t.evaluation + 1) * steps, t.robot_id]
        assert len(t.clusters) == steps
        eps = 0.1 if t.robot_id == 0 else 0.4
        if t.robot_id == 0:  # curiosity: every evaluation from an empty table
            assert t.inherited == 0
            expect = epsilon_labels(stream, eps)
        else:  # discovery: from the inherited table, whose states come first
            assert t.evaluation == 0 or t.inherited > 0
            start = (
                t.counts[: t.inherited]
                - np.bincount(t.clusters, minlength=len(t.counts))[: t.inherited]
            )
            expect = epsilon_labels(
                stream, eps, centroids=t.centroids[: t.inherited].astype(float), counts=start
            )
        assert np.array_equal(t.clusters, expect)
        assert np.bincount(t.clusters, minlength=len(t.counts))[t.inherited :].tolist() == (
            t.counts[t.inherited :].tolist()
        )
    # logged: one point a step, with the agent's cluster index as its class id
    path = tmp_path / "r.rrd"
    _, rec = _recorder(path)
    for t in traces:
        rec.log_sms(
            robot_id=t.robot_id, evaluation=t.evaluation, tick=t.evaluation * steps,
            path_xy=np.random.default_rng(0).uniform(0, 100, (steps, 2)), clusters=t.clusters,
            centroids=t.centroids, counts=t.counts, inherited=t.inherited,
        )  # fmt: skip
    rec.close()
    for r in (0, 1):
        logged = rrd.points(path, f"arena/sms/{r}")
        mine = [t for t in traces if t.robot_id == r]
        assert len(logged) == len(mine)
        for (xy, ids), t in zip(logged, mine, strict=True):
            assert xy.shape == (steps, 2) and np.array_equal(ids, t.clusters)
    inherited = rrd.rows(path, "clusters/1/inherited", "BarChart:values")
    assert len(inherited) == 2  # discovery's evaluations 2 and 4 told their states apart


def test_an_agent_records_nothing_unless_asked(tmp_path):
    agent = AgentBatch([0], ["curiosity"], [robot_seed(0, 0)], config=AgentConfig(2, 10))
    for tick in range(21):
        act, _ = agent.act(Sense(tick, (0,), np.full((1, 8), 0.7), np.zeros(1), np.zeros(1)))
    assert act.done.all() and agent.sms_traces == []


def test_a_resumed_recorded_run_records_its_whole_story_into_a_new_file(tmp_path):
    from experiments.config import ExperimentConfig
    from experiments.runner import Job, run_arena

    jobs = [Job("hard", "curiosity", 0)]
    cfg = ExperimentConfig().replace("run", evaluations=5, steps=60)

    def interrupt(job, evaluations, steps):
        if evaluations == 3:
            raise KeyboardInterrupt  # Ctrl-C after the third evaluation's checkpoint

    with pytest.raises(KeyboardInterrupt):
        run_arena(jobs, cfg, tmp_path, record=True, progress=interrupt)
    run_arena(jobs, cfg, tmp_path, record=True)  # resumed from that checkpoint
    d = tmp_path / "hard/curiosity/run-00"
    one, two = d / "recording.rrd", d / "recording-2.rrd"
    assert len(rrd.rows(one, "fitness/0", "Scalars:scalars")) == 3
    again = rrd.rows(two, "fitness/0", "Scalars:scalars")
    table = np.loadtxt(d / "evaluations.csv", delimiter=",", skiprows=1, usecols=[1])
    # the 3 rows it had, then the 2 it ran: every fitness of the run's table
    assert sorted(v[0] for v in again) == sorted(table.tolist()) and len(table) == 5
    events = [t[0] for t in rrd.rows(two, "events", "TextLog:text")]
    assert "resumed after evaluation 2" in events


def test_a_viewer_that_cannot_be_reached_costs_the_recording_nothing(tmp_path):
    """A closed viewer (or a wrong --viewer-url): the observer's periodic flush and its close
    must not raise, and the file holds every row."""
    from operations.processes import free_port

    path = tmp_path / "r.rrd"
    _, rec = _recorder(path, viewer_url=f"rerun+http://127.0.0.1:{free_port()}/proxy")
    for i in range(20):
        rec.log_poses(i * 10, (0, 1), np.array([[50.0, 50.0], [60.0, 60.0]]), np.zeros(2))
        rec.flush()
    rec.close()
    assert len(rrd.points(path, "arena/robots")) == 20
