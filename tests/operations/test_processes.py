"""The launcher's children: how they are stopped."""

import os
import signal
import sys
import textwrap
import time

import pytest

from operations.processes import Child, stop_all

pytestmark = pytest.mark.processes

CHILD = textwrap.dedent(
    """
    import pathlib, signal, sys, time
    flag = pathlib.Path(sys.argv[1])
    def bye(*_):
        flag.write_text("ended by SIGINT")
        sys.exit(0)
    signal.signal(signal.SIGINT, bye)
    flag.write_text("up")
    while True:
        time.sleep(0.05)
    """
)


def _child(tmp_path, name):
    flag = tmp_path / f"{name}.flag"
    child = Child(name, [sys.executable, "-c", CHILD, str(flag)], tmp_path / f"{name}.log")
    child.start()
    return child, flag


def _wait_up(flag):
    deadline = time.monotonic() + 60
    while not (flag.exists() and flag.read_text() == "up"):
        assert time.monotonic() < deadline, "the child did not start"
        time.sleep(0.05)


def test_a_frozen_child_is_woken_and_ends_on_its_sigint_like_the_others(tmp_path):
    running, running_flag = _child(tmp_path, "running")
    frozen, frozen_flag = _child(tmp_path, "frozen")
    _wait_up(running_flag)
    _wait_up(frozen_flag)
    os.kill(frozen.proc.pid, signal.SIGSTOP)
    stop_all([running, frozen], grace_s=60)
    for child, flag in ((running, running_flag), (frozen, frozen_flag)):
        assert child.proc.returncode == 0, child.log.read_text()  # not -9: no SIGKILL needed
        assert flag.read_text() == "ended by SIGINT"


def test_a_child_that_ignores_sigint_is_killed_after_the_grace(tmp_path):
    stubborn = Child(
        "stubborn",
        [sys.executable, "-c", "import signal, time\n"
         "signal.signal(signal.SIGINT, signal.SIG_IGN)\nprint('up', flush=True)\n"
         "while True: time.sleep(0.05)"],
        tmp_path / "stubborn.log",
    )  # fmt: skip
    stubborn.start()
    deadline = time.monotonic() + 60
    while b"up" not in stubborn.log.read_bytes():
        assert time.monotonic() < deadline
        time.sleep(0.05)
    stop_all([stubborn], grace_s=0.5)
    assert stubborn.proc.returncode == -signal.SIGKILL
