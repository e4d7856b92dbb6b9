"""Zenoh's runtimes: one of one thread unless the environment says otherwise, and a
ZENOH_RUNTIME zenoh cannot read is a clear error. Each case runs in a fresh process: zenoh
reads the variable once, when its first runtime starts."""

import json
import os
import subprocess
import sys

from operations.processes import free_port
from swarm_protocol import node as znode

# a router and a client of it in one process, a message from one to the other over loopback
# TCP (so that every runtime a link needs has started), then the process's threads by name
_EXCHANGE = """
import json, os, sys, time
from swarm_protocol import node as znode
endpoint = sys.argv[1]
router = znode.open_session(znode.SessionOptions("router", listen=(endpoint,)))
client = znode.open_session(znode.SessionOptions("client", connect=(endpoint,)))
sub = router.declare_subscriber("rt/test", znode.zenoh.handlers.FifoChannel(64))  # never full
time.sleep(0.3)  # the subscription reaches the client
for _ in range(20):
    client.put("rt/test", b"x")
    time.sleep(0.01)
got = sub.recv().payload.to_bytes()
names = sorted({open(f"/proc/self/task/{t}/comm").read().strip().rsplit("-", 1)[0]
                for t in os.listdir("/proc/self/task")})
print(json.dumps({"got": got.decode(), "env": os.environ.get("ZENOH_RUNTIME"), "names": names}))
client.close()
router.close()
"""


def _run(env_value: str | None, *args: str) -> subprocess.CompletedProcess:
    """`python args...` (by default the exchange above) with ZENOH_RUNTIME set to
    `env_value`, or unset, and Rust's backtraces off."""
    env = {k: v for k, v in os.environ.items() if k != znode.RUNTIME_ENV}
    if env_value is not None:
        env[znode.RUNTIME_ENV] = env_value
    env["RUST_BACKTRACE"] = "0"
    args = args or ("-c", _EXCHANGE, f"tcp/127.0.0.1:{free_port()}")
    return subprocess.run(
        [sys.executable, *args], env=env, capture_output=True, text=True, timeout=60
    )


def test_a_node_runs_zenoh_on_one_runtime_unless_its_environment_sets_one():
    done = _run(None)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["got"] == "x" and out["env"] == znode.ONE_RUNTIME
    zenoh_roles = {n for n in out["names"] if n in ("app", "acc", "rx", "tx", "net")}
    assert zenoh_roles == {"app"}, out["names"]
    # control: the user's own setting is kept, and zenoh's other runtimes then start
    own = "(rx: (worker_threads: 1))"
    done = _run(own)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["got"] == "x" and out["env"] == own
    assert {"rx", "acc", "app"} <= set(out["names"]), out["names"]


def test_a_zenoh_runtime_setting_zenoh_cannot_read_stops_a_node_naming_it():
    bad = "(rx: (bogus: 1))"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    done = _run(bad, "-m", "world_server", "--run-id", "rt", "--listen", endpoint)
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("world_server: zenoh failed opening a session with ZENOH_RUNTIME=")
    assert bad in last and "bogus" in last
