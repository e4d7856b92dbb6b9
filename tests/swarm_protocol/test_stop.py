"""How a node's process ends: `on_stop` bounds the stop a signal starts, `exit_now` ends the
process without the interpreter's finalization."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from operations.processes import free_port

pytestmark = pytest.mark.processes
ROOT = Path(__file__).resolve().parents[2]

# a zenoh session with a callback subscriber that is never closed: its callback thread is not
# a daemon, and a plain exit would wait for it for ever (MIDDLEWARE.md, "Hang at exit")
UNCLOSED = textwrap.dedent(
    """
    import sys, zenoh
    from swarm_protocol import node as znode
    conf = znode.build_config(znode.SessionOptions("router", listen=(sys.argv[1],)))
    session = zenoh.open(conf)
    sub = session.declare_subscriber("x/**", lambda sample: None)
    print("row written", flush=False)  # buffered: exit_now must flush it
    print("said on stderr", file=sys.stderr)
    znode.exit_now(int(sys.argv[2]))
    """
)

# a node whose stop does not end it: its main thread goes on after the signal
STUCK = textwrap.dedent(
    """
    import sys, time
    from swarm_protocol import node as znode
    znode.STOP_GRACE_S = float(sys.argv[1])
    def stop():
        print("stop asked", flush=True)
    znode.on_stop(stop)
    print("up", flush=True)
    def stuck_here():
        while True:
            time.sleep(0.05)
    stuck_here()
    """
)


def test_exit_now_ends_a_process_whose_zenoh_threads_would_keep_it_alive():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-c", UNCLOSED, endpoint, "7"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # stdout buffered
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 7, done.stderr[-2000:]
    assert done.stdout == "row written\n"  # flushed before os._exit
    assert "said on stderr" in done.stderr


def _signalled(script: str, grace_s: str, signum: int) -> tuple[str, str, int, float]:
    """`script` run with `grace_s`, sent `signum` once it is up: its stdout, its stderr, its
    status and the seconds from the signal to its end."""
    proc = subprocess.Popen(
        [sys.executable, "-c", script, grace_s], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout.readline() == "up\n"
        sent = time.monotonic()
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=60)
        return out, err, proc.returncode, time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_a_node_still_running_after_the_grace_prints_its_stacks_and_exits():
    out, err, status, waited = _signalled(STUCK, "1.0", signal.SIGINT)
    assert "stop asked" in out  # the node's own stop ran first
    assert status == 1
    assert waited >= 1.0  # not before the grace
    assert "Timeout (0:00:01)!" in err  # faulthandler's watchdog
    assert "stuck_here" in err  # and where the main thread was


def test_a_node_that_ends_within_the_grace_ends_with_its_own_status():
    ends = STUCK.replace("stuck_here()\n", "time.sleep(2)\nznode.exit_now(0)\n")
    assert ends.endswith("exit_now(0)\n")
    out, err, status, _ = _signalled(ends, "30", signal.SIGTERM)
    assert "stop asked" in out
    assert status == 0
    assert "Timeout" not in err
