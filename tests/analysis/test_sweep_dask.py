"""A sweep on a real Dask cluster on loopback: a ``dask scheduler`` and two ``dask worker``
processes; one worker is killed (-9) mid-run, and every variant still ends with the same
``summary.csv`` as the local run."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from operations.processes import free_port
from tests.analysis.conftest import command, variants_only

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _start(args, log):
    return subprocess.Popen(
        args, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )


def _wait_for_workers(address, count, timeout_s=60):
    from dask.distributed import Client

    with Client(address, timeout="30s") as client:
        client.wait_for_workers(count, timeout=timeout_s)
        return {pid: addr for addr, pid in client.run(os.getpid).items()}


def _busy_workers(address, pids):
    """The pids of the workers that the scheduler sees running a task now."""
    from dask.distributed import Client

    with Client(address, timeout="30s") as client:
        processing = client.processing()
    return {pid for pid, addr in pids.items() if processing.get(addr)}


def test_a_sweep_on_a_dask_cluster_survives_a_killed_worker(swept, tmp_path):
    # two variants of the reference's budget (one shares runs with the other), no final stage
    names = ("baseline", "curiosity-eps-0.3")
    study, local = tmp_path / "study.toml", swept
    study.write_text(variants_only(*names, final=False))
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = []
    try:
        with open(logs / "scheduler.log", "w") as log:
            procs.append(_start(
                [BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                 "--no-dashboard"], log,
            ))  # fmt: skip
        for i in range(2):
            with open(logs / f"worker-{i}.log", "w") as log:
                procs.append(_start(
                    [BIN / "dask", "worker", address, "--host", "127.0.0.1", "--nthreads",
                     "1", "--no-nanny", "--no-dashboard", "--name", f"w{i}"], log,
                ))  # fmt: skip
        workers = _wait_for_workers(address, 2)
        assert set(workers) == {p.pid for p in procs[1:]}
        out = tmp_path / "cluster"
        sweep = subprocess.Popen(
            command("sweep", study, "--out", out, "--workers", 2, "--scheduler", address),
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            start_new_session=True,
        )  # fmt: skip
        procs.append(sweep)
        deadline = time.monotonic() + 300
        victim = None
        while time.monotonic() < deadline and victim is None and sweep.poll() is None:
            if list(out.glob("*/*/*/run-*/state-*.bin")):
                busy = min(_busy_workers(address, workers), default=None)
                if busy is not None:
                    # frozen, then asked again once what it sent before the freeze has
                    # arrived: still processing, so the kill lands mid-task, however fast
                    # the machine (a task that ended meanwhile: let it go on, try again)
                    os.kill(busy, signal.SIGSTOP)
                    time.sleep(0.5)
                    if busy in _busy_workers(address, workers):
                        victim = busy
                    else:
                        os.kill(busy, signal.SIGCONT)
            time.sleep(0.01)
        assert victim is not None, "no worker was ever caught running a task"
        os.kill(victim, signal.SIGKILL)  # mid-task: its runs have checkpoints, not all
        _, err = sweep.communicate(timeout=600)
        assert sweep.returncode == 0, err
        assert next(p for p in procs if p.pid == victim).wait(timeout=30) == -signal.SIGKILL
        for name in names:
            assert (out / name / "summary.csv").read_bytes() == (
                local / name / "summary.csv"
            ).read_bytes(), name
        for rel in (
            "baseline/medium/curiosity/run-01",
            "curiosity-eps-0.3/medium/curiosity/run-00",
        ):
            for f in ("evaluations.csv", "visits.bin"):
                assert (out / rel / f).read_bytes() == (local / rel / f).read_bytes()
        assert not (out / "final").exists()
        assert "Dask cluster at tcp://127.0.0.1" in (out / "wall_time.txt").read_text()
        scheduler_log = (logs / "scheduler.log").read_text()
        assert f"Remove worker addr: {workers[victim]}" in scheduler_log  # it saw it die
    finally:
        for p in reversed(procs):  # only the processes this test started, by pid
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(timeout=20)
