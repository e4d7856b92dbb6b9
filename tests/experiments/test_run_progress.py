"""The swarm launcher's progress: a bar with the time left on a terminal, lines otherwise."""

import io

from operations.launch import RunProgress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_on_a_terminal_a_bar_counts_written_evaluations(monkeypatch):
    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    bar = RunProgress(40)
    bar.written(10)
    bar.written(8)  # progress never goes back
    bar.status(500, 4, 250.0, 1, 4)
    bar.close()
    text = term.getvalue()
    assert "evaluations written" in text and "10/40" in text
    assert "tick 500: 4 robots, 250 ticks/s, 1/4 agents done" in text


def test_without_a_terminal_it_prints_a_line_every_few_seconds(monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    bar = RunProgress(40, every_s=3600)
    bar.written(5)
    bar.status(100, 4, 90.0, 0, 4)  # the first status is printed at once
    bar.written(12)
    bar.status(200, 4, 95.0, 0, 4)  # within every_s: not printed
    bar.close()  # the last state
    lines = log.getvalue().splitlines()
    assert lines == [
        "tick 100: 4 robots, 90 ticks/s, 0/4 agents done, 5/40 evaluations written",
        "tick 200: 4 robots, 95 ticks/s, 0/4 agents done, 12/40 evaluations written",
    ]
