"""The secured swarm: TLS, user/password authentication and the access-control list."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.integration.conftest import ROOT, rows, wait_for

pytestmark = pytest.mark.integration


@pytest.fixture
def secure_dir(tmp_path):
    out = tmp_path / "secure"
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    subprocess.run(
        [
            sys.executable,
            "-m",
            "experiments",
            "secure",
            "3",
            "--out",
            str(out),
            "--port",
            str(port),
            "--test-certs",
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=120,
    )
    return out


def test_robot_2_cannot_drive_robot_1_and_no_credentials_cannot_join(launched, secure_dir):
    from swarm_protocol import codec
    from swarm_protocol.keys import Keys
    from swarm_protocol.messages import Act
    from swarm_protocol.node import SessionOptions, open_session

    start, out = launched
    proc = start(2, "--evaluations", "4", "--steps", "300", "--secure", str(secure_dir))
    wait_for(lambda: len(rows(out)) >= 1, 180, "the secured swarm to run")
    info = json.loads((out / "pids.json").read_text())
    keys = Keys(info["run_id"])
    endpoint = (secure_dir / "endpoint.txt").read_text().strip()
    with pytest.raises(ConnectionError):
        open_session(SessionOptions("client", connect=(endpoint,)))  # no credentials
    rogue = open_session(SessionOptions("client", config_file=secure_dir / "agent-2.json5"))
    forged = codec.encode(
        Act(
            10**9,
            (1,),
            np.full((1, 2), 5.0),
            np.zeros(1, np.int64),
            np.zeros(1, np.int64),
            np.zeros(1, bool),
        )
    )
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 4:
            rogue.put(keys.act("agent-1"), forged)  # drive robot 1 with robot 2's password
            rogue.put(keys.sense("agent-0"), b"\x00forged sense")  # pose as the world
            rogue.put(keys.eval(0), b"\x00forged report")
            time.sleep(0.005)
    finally:
        rogue.close()
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]  # the access rules let the real swarm run
    got = sorted((int(r["robot_id"]), int(r["evaluation"])) for r in rows(out))
    assert got == [(r, e) for r in range(2) for e in range(4)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["drops"]["world"] == {}  # the forged acts never reached the world
    assert summary["drops"]["observer"] == {}  # nor the forged reports the observer
    assert "dropping a bad message" not in (out / "logs/agent-0.log").read_text()
    assert "tls/" in (secure_dir / "endpoint.txt").read_text()
