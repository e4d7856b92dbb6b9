"""The study's progress bar: counted from the run directories' checkpoints, across stages."""

import io

from experiments.config import ExperimentConfig
from experiments.tasks import Progress, Task, evaluations_done
from observer.summary import Job
from swarm_protocol.files import Checkpoints


class Terminal(io.StringIO):
    def isatty(self):
        return True


def _task(root, evaluations, runs=2):
    cfg = ExperimentConfig().replace("run", evaluations=evaluations, steps=100)
    return Task(cfg, str(root), tuple(Job("medium", "curiosity", k) for k in range(runs)))


def test_the_bar_counts_checkpointed_robot_steps_and_what_is_still_to_come(tmp_path, monkeypatch):
    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    stage1 = _task(tmp_path / "s1", evaluations=10)
    Checkpoints(stage1.jobs[0].directory(tmp_path / "s1")).write(4, b"state")
    assert evaluations_done(tmp_path / "s1", stage1.jobs[0]) == 4
    assert evaluations_done(tmp_path / "s1", stage1.jobs[1]) == 0
    bar = Progress(desc="study")
    bar.add([stage1], pending=5000)  # a final stage of 5000 robot-steps, not yet planned
    assert bar.bar.total == 2 * 10 * 100 + 5000 and bar.done == 400
    Checkpoints(stage1.jobs[1].directory(tmp_path / "s1")).write(10, b"state")
    bar.update()
    assert bar.done == 400 + 1000
    # the final stage continues from 10 evaluations: its runs count from there
    final = _task(tmp_path / "final", evaluations=30)
    Checkpoints(final.jobs[0].directory(tmp_path / "final")).write(12, b"state")
    bar.add([final], offset=10)
    assert bar.bar.total == 2000 + 2 * 20 * 100  # the estimate replaced by the stage's size
    assert bar.done == 1400 + 200
    bar.close()
    text = term.getvalue()
    assert "study" in text and "step" in text


def test_without_a_terminal_a_line_says_how_far_it_is_every_few_minutes(tmp_path, monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    task = _task(tmp_path, evaluations=4, runs=1)
    checkpoints = Checkpoints(task.jobs[0].directory(tmp_path))
    checkpoints.write(1, b"state")
    quiet = Progress(desc="study", log_every_s=3600)
    quiet.add([task])
    assert quiet.done == 100
    checkpoints.write(2, b"state")
    quiet.update()  # not due: the run directories are not read again
    assert quiet.done == 100 and log.getvalue() == ""
    bar = Progress(desc="study", log_every_s=0)
    bar.add([task])
    checkpoints.write(3, b"state")
    bar.update()
    line = log.getvalue().splitlines()[-1]
    assert line.startswith("study: 75% (300 of 400 robot-steps), ") and "left" in line
    checkpoints.write(4, b"state")
    bar.close()
    assert log.getvalue().splitlines()[-1].startswith("study: 100% (400 of 400 robot-steps)")
