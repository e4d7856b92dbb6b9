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
    bar.seen(100, 4, now=10.0)
    bar.status(100, 4, 90.0, 0, 4)  # the first status is printed at once
    bar.written(12)
    bar.seen(200, 4, now=11.25)
    bar.status(200, 4, 95.0, 0, 4)  # within every_s: not printed
    bar.close()  # the run as a whole
    lines = log.getvalue().splitlines()
    assert lines == [
        "tick 100: 4 robots, 90 ticks/s, 0/4 agents done, 5/40 evaluations written",
        "tick 200: 4 robots, 80 ticks/s on average, 0/4 agents done, 12/40 evaluations written",
    ]


def test_the_closing_line_is_the_whole_run_though_its_agents_have_left(monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    bar = RunProgress(6, every_s=3600)
    bar.seen(0, 0, now=5.0)  # the world is up, nobody in
    bar.seen(0, 3, now=6.0)  # the clock starts
    bar.seen(300, 3, now=6.5)  # every agent finished
    bar.seen(300, 0, now=7.0)  # and they left
    bar.seen(120, 3, now=7.1)  # a status that came late says nothing new
    bar.written(6)
    bar.status(300, 0, 0.0, 3, 3)
    bar.close()
    assert log.getvalue().splitlines()[-1] == (
        "tick 300: 3 robots, 600 ticks/s on average, 3/3 agents done, 6/6 evaluations written"
    )


def test_a_run_that_never_heard_from_its_world_closes_without_a_line(monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    bar = RunProgress(6, every_s=3600)
    bar.close()
    assert log.getvalue() == ""
