"""The in-process runner's compiled stretches of ticks (`experiments.fused`) give the Python
path's results, bit for bit, and make nearly every tick; an isolated arena's blocks of runs
(`runner.BLOCK_ROBOTS`) give one block's."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest

from experiments import fused, runner
from experiments.config import ExperimentConfig
from experiments.runner import Job, run_arena
from world_server.physics import Physics

FITNESSES = ("curiosity", "discovery", "displacement", "novelty")


class _Python:
    """A FusedTicks that never runs: every tick takes the Python path."""

    def __init__(self, *args) -> None:
        self.ticks = 0

    def run(self) -> int:
        return 0


def _run(tmp: Path, jobs, cfg, monkeypatch, *, compiled: bool, record: bool = False,
         progress=None):  # fmt: skip
    """The run directory's files (name -> bytes; recordings left out) and the stretches'
    FusedTicks."""
    made = []

    class Counted(fused.FusedTicks):
        def __init__(self, *args) -> None:
            super().__init__(*args)
            made.append(self)

    with monkeypatch.context() as m:
        m.setattr(runner, "FusedTicks", Counted if compiled else _Python)
        run_arena(jobs, cfg, tmp, record=record, progress=progress)
    files = {
        str(p.relative_to(tmp)): p.read_bytes()
        for p in sorted(tmp.rglob("*"))
        if p.is_file() and p.suffix != ".rrd"
    }
    return files, made


def _stretches(monkeypatch) -> list[int]:
    """The ticks each `FusedTicks._stretch` call makes from here on (0: it made none)."""
    calls = []
    stretch = fused.FusedTicks._stretch

    def counted(self):
        made = stretch(self)
        calls.append(made)
        return made

    monkeypatch.setattr(fused.FusedTicks, "_stretch", counted)
    return calls


def _config(evaluations: int = 3, steps: int = 300, **world) -> ExperimentConfig:
    cfg = ExperimentConfig().replace("run", evaluations=evaluations, steps=steps)
    return cfg.replace("world", **world) if world else cfg


@pytest.mark.parametrize(
    ("arena", "world", "runs"),
    [
        ("hard", {}, 4),
        ("medium", {}, 4),
        ("hard", {"mode": "shared"}, 2),
    ],
)
def test_stretches_give_the_python_paths_files_bit_for_bit(tmp_path, monkeypatch, arena, world,
                                                            runs):  # fmt: skip
    cfg = _config(**world)
    jobs = [Job(arena, f, k) for f in FITNESSES for k in range(runs)]
    python, _ = _run(tmp_path / "python", jobs, cfg, monkeypatch, compiled=False)
    compiled, made = _run(tmp_path / "compiled", jobs, cfg, monkeypatch, compiled=True)
    (stretch,) = made
    assert stretch.eligible
    # every tick but two an evaluation: the run's first, each evaluation's last act, and each
    # later evaluation's first act (after the agent's report)
    ticks = cfg.run.evaluations * cfg.run.steps
    assert stretch.ticks == ticks - 2 * cfg.run.evaluations
    assert sorted(compiled) == sorted(python)
    assert len(python) > 4 * runs  # results, visits and checkpoints of every run
    for name in python:
        assert compiled[name] == python[name], name


def test_stretches_under_the_stop_on_contact_model_and_with_parked_robots(tmp_path, monkeypatch):
    """Stop-on-contact (a kernel the world's step calls only under that model), and enough
    robots that pymunk's discs are parked."""
    cfg = _config(physics={"contact": "stop"})
    jobs = [Job("hard", f, k) for f in ("curiosity", "displacement") for k in range(6)]
    python, _ = _run(tmp_path / "python", jobs, cfg, monkeypatch, compiled=False)
    parked = []
    step_args = Physics.step_args

    def spy(self):
        args = step_args(self)
        parked.append(args[-3])
        return args

    monkeypatch.setattr(Physics, "step_args", spy)
    compiled, made = _run(tmp_path / "compiled", jobs, cfg, monkeypatch, compiled=True)
    assert made[0].ticks > 0 and any(parked)
    assert compiled == python


def test_a_recorded_run_stretches_too_and_keeps_its_sms_and_paths(tmp_path, monkeypatch):
    cfg = _config(evaluations=2, steps=200)
    jobs = [Job("medium", f, k) for f in ("curiosity", "discovery") for k in range(2)]
    python, _ = _run(tmp_path / "python", jobs, cfg, monkeypatch, compiled=False, record=True)
    compiled, made = _run(tmp_path / "compiled", jobs, cfg, monkeypatch, compiled=True, record=True)
    assert made[0].ticks > 0
    assert compiled == python
    assert any((tmp_path / "compiled").rglob("*.rrd"))


def test_a_moved_pymunk_buffer_ends_the_stretch_and_python_finishes_the_tick(tmp_path, monkeypatch):
    """pymunk's position buffer only moves when it grows, which a stretch (no robot comes or
    goes) never sees; if it did, the tick is finished in Python. Faked: every stretch is told
    the buffer is elsewhere, so each ends after one tick whose cast Python makes."""
    cfg = _config(evaluations=2, steps=150)
    jobs = [Job("hard", f, k) for f in FITNESSES for k in range(3)]
    python, _ = _run(tmp_path / "python", jobs, cfg, monkeypatch, compiled=False)
    step_args = Physics.step_args

    def elsewhere(self):  # the address it was at: 8 bytes on
        args = step_args(self)
        return (*args[:-2], args[-2] + 8, args[-1])

    monkeypatch.setattr(Physics, "step_args", elsewhere)
    compiled, made = _run(tmp_path / "compiled", jobs, cfg, monkeypatch, compiled=True)
    assert made[0].ticks >= 100  # one tick a stretch
    assert compiled == python


def test_batches_the_stretch_cannot_make_take_the_python_path(tmp_path, monkeypatch):
    """Curiosity with k-means watches every tick in Python: not eligible, same results."""
    cfg = _config(evaluations=2, steps=100).replace("fitness", curiosity={"clustering": "kmeans"})
    jobs = [Job("hard", "curiosity", k) for k in range(2)]
    python, _ = _run(tmp_path / "python", jobs, cfg, monkeypatch, compiled=False)
    compiled, made = _run(tmp_path / "compiled", jobs, cfg, monkeypatch, compiled=True)
    assert not made[0].eligible and made[0].ticks == 0
    assert compiled == python


def test_without_a_clusterer_one_stretch_makes_an_evaluations_common_ticks(tmp_path, monkeypatch):
    """Only a clusterer's growing table ends a stretch early: a batch without one (displacement
    and novelty) makes each evaluation's common ticks in one call."""
    cfg = _config(evaluations=3, steps=200)
    jobs = [Job("hard", f, k) for f in ("displacement", "novelty") for k in range(2)]
    calls = _stretches(monkeypatch)
    _run(tmp_path, jobs, cfg, monkeypatch, compiled=True)
    assert [t for t in calls if t] == [cfg.run.steps - 2] * cfg.run.evaluations


def test_a_full_clusterer_table_does_not_end_stretches(tmp_path, monkeypatch):
    """A table grows (a stretch ends for that) only up to ``max_clusters``; full, it stays as
    it is, and stretches run to the evaluation's end again."""
    cfg = _config(evaluations=3, steps=300).replace("fitness", max_clusters=16)
    jobs = [Job("hard", f, k) for f in ("curiosity", "discovery") for k in range(2)]
    calls = _stretches(monkeypatch)
    python, _ = _run(tmp_path / "python", jobs, cfg, monkeypatch, compiled=False)
    compiled, _ = _run(tmp_path / "compiled", jobs, cfg, monkeypatch, compiled=True)
    assert compiled == python
    sizes = [
        int(row["sms_count"])
        for name, data in compiled.items()
        if name.endswith("evaluations.csv")
        for row in csv.DictReader(io.StringIO(data.decode()))
    ]
    assert max(sizes) == 16  # full tables
    # the table starts at 16 slots, so it never grows: one stretch an evaluation
    assert len([t for t in calls if t]) == cfg.run.evaluations


def test_an_isolated_arenas_blocks_give_one_blocks_files_and_take_turns(tmp_path, monkeypatch):
    """Blocks of 3 robots (`BLOCK_ROBOTS`), each in its own World, give the bytes of one block
    of all 8; every run reports an evaluation before any run reports the next."""
    cfg = _config(evaluations=3, steps=150)
    jobs = [Job("hard", f, k) for f in FITNESSES for k in range(2)]
    one, made = _run(tmp_path / "one", jobs, cfg, monkeypatch, compiled=True)
    assert len(made) == 1
    monkeypatch.setattr(runner, "BLOCK_ROBOTS", 3)
    reported = []
    blocks, made = _run(tmp_path / "blocks", jobs, cfg, monkeypatch, compiled=True,
                        progress=lambda job, done, steps: reported.append(done))  # fmt: skip
    assert [len(f.slots) for f in made] == [3, 3, 2]
    assert all(f.ticks > 0 for f in made)
    assert blocks == one
    assert reported == [0] * 8 + [1] * 8 + [2] * 8 + [3] * 8


def test_a_shared_arena_is_one_block_whatever_its_size(tmp_path, monkeypatch):
    """Robots that meet must step in one World."""
    monkeypatch.setattr(runner, "BLOCK_ROBOTS", 1)
    cfg = _config(evaluations=1, steps=50, mode="shared")
    _, made = _run(tmp_path, [Job("hard", "curiosity", k) for k in range(3)], cfg, monkeypatch,
                   compiled=True)  # fmt: skip
    assert [len(f.slots) for f in made] == [3]


def test_blocks_resumed_at_different_evaluations_end_with_the_same_bytes(tmp_path, monkeypatch):
    """Interrupted when the first block has reported evaluation 2 and the others have not, then
    run again: each block resumes from its own checkpoints."""
    monkeypatch.setattr(runner, "BLOCK_ROBOTS", 2)
    cfg = _config(evaluations=4, steps=100)
    jobs = [Job("medium", f, k) for f in ("curiosity", "novelty") for k in range(3)]
    whole, _ = _run(tmp_path / "whole", jobs, cfg, monkeypatch, compiled=True)

    def interrupt(job, done, steps):
        if done == 2:
            raise KeyboardInterrupt

    resumed = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        _run(resumed, jobs, cfg, monkeypatch, compiled=True, progress=interrupt)
    done = []
    files, _ = _run(resumed, jobs, cfg, monkeypatch, compiled=True,
                    progress=lambda j, d, s: done.append(d))  # fmt: skip
    assert done[:6] == [2, 1, 1, 1, 1, 1]  # where each run's checkpoint left it
    assert files == whole


def test_a_recorded_run_in_blocks_gets_each_evaluations_sms(tmp_path, monkeypatch):
    """A recording takes its evaluation's sms by robot id, which blocks do not renumber: the
    sms of a run in the second block are its own, as in one block."""
    from observer.recorder import RunRecording

    seen: list[tuple] = []
    evaluation = RunRecording.evaluation

    def spy(self, **kwargs):
        sms = kwargs["sms"]
        seen.append((self.run, kwargs["evaluation"], None if sms is None else sms.counts.tobytes()))
        return evaluation(self, **kwargs)

    def recorded(block: int) -> list:
        seen.clear()
        monkeypatch.setattr(runner, "BLOCK_ROBOTS", block)
        with monkeypatch.context() as m:
            m.setattr(RunRecording, "evaluation", spy)
            run_arena(jobs, cfg, tmp_path / f"block-{block}", record=True)
        return sorted(seen)

    cfg = _config(evaluations=2, steps=100)
    jobs = [Job("medium", "curiosity", k) for k in range(3)]
    one, blocks = recorded(8), recorded(1)
    assert len(one) == 6 and all(sms is not None for _, _, sms in one)
    assert blocks == one
