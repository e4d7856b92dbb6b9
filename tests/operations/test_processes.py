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
    signal.signal(signal.SIGINT, signal.SIG_IGN if sys.argv[2] == "ignore" else bye)
    flag.write_text("up")
    while True:
        time.sleep(0.05)
    """
)


def _started(tmp_path, name, on_sigint="end"):
    """A child that ends on SIGINT (or ignores it), once it is up; and its flag file."""
    flag = tmp_path / f"{name}.flag"
    child = Child(
        name, [sys.executable, "-c", CHILD, str(flag), on_sigint], tmp_path / f"{name}.log"
    )
    child.start()
    deadline = time.monotonic() + 60
    while not (flag.exists() and flag.read_text() == "up"):
        assert time.monotonic() < deadline, "the child did not start"
        time.sleep(0.05)
    return child, flag


def test_a_frozen_child_is_woken_and_ends_on_its_sigint_like_the_others(tmp_path):
    running, running_flag = _started(tmp_path, "running")
    frozen, frozen_flag = _started(tmp_path, "frozen")
    os.kill(frozen.proc.pid, signal.SIGSTOP)
    stop_all([running, frozen], grace_s=60)
    for child, flag in ((running, running_flag), (frozen, frozen_flag)):
        assert child.proc.returncode == 0, child.log.read_text()  # not -9: no SIGKILL needed
        assert flag.read_text() == "ended by SIGINT"


def test_a_child_that_ignores_sigint_is_killed_after_the_grace(tmp_path):
    stubborn, _ = _started(tmp_path, "stubborn", on_sigint="ignore")
    stop_all([stubborn], grace_s=0.5)
    assert stubborn.proc.returncode == -signal.SIGKILL
