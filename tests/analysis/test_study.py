"""Study files: what they override, which runs variants share, and the errors they get."""

from importlib import resources

import pytest

from analysis.study import load_study
from swarm_protocol.errors import ConfigError, SwarmError

HEAD = """
[study]
name = "t"
[budget]
arenas = ["medium"]
runs = 2
evaluations = 3
steps = 50
"""


def _study(tmp_path, text, head=HEAD):
    path = tmp_path / "s.toml"
    path.write_text(head + text)
    return load_study(path)


def test_the_shipped_study_is_the_issue_s_design():
    path = resources.files("experiments").joinpath("studies/paper-sensitivity.toml")
    study = load_study(path)
    b = study.budget
    assert (b.arenas, b.runs, b.evaluations, b.steps) == (("medium", "hard"), 11, 1000, 2000)
    assert len(b.fitnesses) == 4 and (study.final_evaluations, study.closest) == (2000, 2)
    by_name = {v.name: v for v in study.variants}
    assert by_name["embodied"].config.run.protocol == "embodied"
    assert by_name["speed-3"].config.robot.max_translation_units == 3.0
    assert by_name["rotation-30"].config.robot.max_rotation_deg == 30.0
    assert by_name["range-64"].config.world.sensors.range_units == 64.0
    assert by_name["curiosity-eps-0.1"].config.fitness.curiosity.epsilon == 0.1
    assert by_name["discovery-eps-0.6"].config.fitness.discovery.epsilon == 0.6
    assert by_name["no-restart"].config.evolution.restart_after == 0
    assert by_name["stop-on-contact"].config.world.physics.contact == "stop"
    assert by_name["cell-20"].config.metrics.cell_sides[0] == 20.0
    assert by_name["visits-steps"].config.metrics.visits == "steps"
    base = by_name["baseline"].config
    assert base.run.evaluations == 1000 and base.robot.max_translation_units == 1.0
    # which runs each variant simulates: the analysis variants none, an epsilon variant its
    # own fitness's 22 runs, the others all 88
    owners, own = {}, {}
    for v in study.variants:
        own[v.name] = 0
        for job in b.jobs():
            k = v.run_key(job)
            if k not in owners:
                owners[k] = v.name
                own[v.name] += 1
    assert own["cell-16"] == own["cell-20"] == own["visits-steps"] == 0
    assert own["curiosity-eps-0.3"] == own["discovery-eps-0.3"] == 22
    assert own["baseline"] == own["stop-on-contact"] == own["embodied"] == 88
    assert sum(own.values()) == 8 * 88 + 4 * 22


def test_in_a_shared_arena_variants_share_no_run_of_another_fitness(tmp_path):
    (tmp_path / "base.toml").write_text('[world]\nmode = "shared"\n')
    variants = '[[variant]]\nname = "baseline"\n[[variant]]\nname = "eps"\n'
    variants += 'set = { "fitness.curiosity.epsilon" = 0.3 }\n'
    study = _study(tmp_path, variants, head=HEAD.replace("[study]", '[study]\nbase = "base.toml"'))
    base, eps = study.variants
    assert base.config.world.mode == "shared"
    jobs = [j for j in study.budget.jobs() if j.fitness == "novelty"]
    assert all(base.run_key(j) != eps.run_key(j) for j in jobs)  # robots meet in the arena


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[[variant]]\nname = "baseline"\n[[variant]]\nname = "baseline"\n',
         "two variants are named 'baseline'"),
        ('[[variant]]\nname = "baseline"\n[[variant]]\nname = "v"\nset = { "robot.speed" = 2 }\n',
         "variant 'v'.*'robot.speed': unknown key 'speed'"),
        ('[[variant]]\nname = "baseline"\n[[variant]]\nname = "v"\nset = { "robo.x" = 2 }\n',
         "variant 'v'.*no table 'robo'"),
        ('[[variant]]\nname = "baseline"\n[[variant]]\nname = "v"\n'
         'set = { "robot.max_translation_units" = -1.0 }\n', "variant 'v'.*max_translation"),
        ('[[variant]]\nname = "baseline"\n[[variant]]\nname = "v"\n'
         'set = { "world.physics.contact" = "bounce" }\n', "variant 'v'.*contact"),
        ('[[variant]]\nname = "baseline"\n[[variant]]\nname = "v"\n'
         'set = { "run.evaluations" = 9 }\n', "variant 'v'.*belongs to the \\[budget\\]"),
        ('[[variant]]\nname = "baseline"\n[[variant]]\nname = "v"\ncolour = "red"\n',
         "variant 'v'.*unknown key.*'colour'"),
        ('[[variant]]\nname = "v"\n', "needs a variant named 'baseline'"),
        ('[[variant]]\nname = "baseline"\nset = { "robot.max_rotation_deg" = 30.0 }\n',
         "the baseline overrides nothing"),
        ('[[variant]]\nname = "bad name"\n', "letters, digits"),
        ('[extra]\n[[variant]]\nname = "baseline"\n', "unknown key.*'extra'"),
    ],
)  # fmt: skip
def test_a_bad_study_is_refused_naming_the_variant_and_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        _study(tmp_path, text)


@pytest.mark.parametrize(
    ("budget", "message"),
    [
        ("runs = 0", "runs: expected an integer >= 1"),
        ('fitnesses = ["curiosity", "speed"]', "unknown \\['speed'\\]"),
        ('arenas = ["nowhere"]', "nowhere"),
        ("walls = 3", "\\[budget\\]: unknown key.*'walls'"),
    ],
)
def test_a_bad_budget_is_refused(tmp_path, budget, message):
    head = HEAD.replace("runs = 2\n", "").replace('arenas = ["medium"]\n', "")
    head = head.replace("[budget]\n", f"[budget]\n{budget}\n")
    with pytest.raises(SwarmError, match=message):  # a ConfigError, or the arena's own error
        _study(tmp_path, '[[variant]]\nname = "baseline"\n', head=head)


def test_a_sweep_at_another_budget_says_it_is_a_pilot(tmp_path):
    from analysis.sweep_report import _pilot

    study = _study(tmp_path, '[final]\nevaluations = 6\n[[variant]]\nname = "baseline"\n')
    assert _pilot(study) == []
    pilot = study.with_budget(evaluations=2).with_final(4)
    text = " ".join(_pilot(pilot))
    assert "A pilot" in text and "2 evaluations" in text and "study file's 3" in text
    assert pilot.variant("baseline").config.run.evaluations == 2
    with pytest.raises(ConfigError, match="fewer than the budget"):
        study.with_final(2)
