"""Starting and stopping the processes of a swarm: the one way it is done.

A `Child` is started in a session of its own (Ctrl-C reaches its parent, which stops it) and
dies with its parent however that dies (`die_with_parent`), logs to its own file, and is
stopped by pid only (`stop_all`: SIGINT, then SIGKILL after a grace period). The launcher,
the swarm benchmarks and the integration tests all start processes this way.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from swarm_protocol.files import EXIT_WRITE_FAILED, die_with_parent


@dataclass
class Child:
    name: str
    cmd: list[str]
    log: Path
    proc: subprocess.Popen | None = None
    restarts: int = 0
    finished: bool = False
    history: list[int] = field(default_factory=list)
    on_start: object = None
    restart_cmd: list[str] | None = None  # the command of a restart, if not `cmd`

    def start(self) -> None:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.log, "ab")  # noqa: SIM115 - the child owns it; closed when it exits
        cmd = self.cmd if self.restarts == 0 or self.restart_cmd is None else self.restart_cmd
        self.proc = subprocess.Popen(
            cmd,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C reaches the launcher, which stops the children
            preexec_fn=die_with_parent,  # and if the launcher dies, they die with it
        )
        fh.close()
        if self.on_start is not None:
            self.on_start()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_ready(child: Child, word: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if child.log.exists() and word.encode() in child.log.read_bytes():
            return
        if not child.alive:
            raise RuntimeError(
                f"{child.name} exited ({child.proc.returncode}) before it was "
                f"ready; see {child.log}"
            )
        time.sleep(0.05)
    raise RuntimeError(f"{child.name} not ready after {timeout_s:.0f} s; see {child.log}")


def stop_all(children: list[Child], grace_s: float = 10.0) -> None:
    """SIGINT, then SIGKILL after `grace_s`, to the children this launcher started. A child
    stopped by SIGSTOP (a debugger, ^Z, a test freezing it) is continued after its SIGINT, as a
    shell's kill does, so that it ends as cleanly as the others instead of waiting for the
    SIGKILL."""
    running = [c for c in children if c.alive]
    for c in running:
        with contextlib.suppress(ProcessLookupError):
            os.kill(c.proc.pid, signal.SIGINT)
            os.kill(c.proc.pid, signal.SIGCONT)  # the pending SIGINT is delivered on waking
    deadline = time.monotonic() + grace_s
    for c in running:
        try:
            c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.kill(c.proc.pid, signal.SIGKILL)
            c.proc.wait(timeout=10)


def tend_agents(agents: list[Child], *, restart: str, max_restarts: int) -> list[Child]:
    """Deal with the agents that exited since the last look; returns those that finished.

    Exit 0 finishes an agent; a failed checkpoint write ends the run (`RuntimeError`); any
    other exit restarts it (it resumes from its checkpoint) under ``restart="on-failure"``,
    at most `max_restarts` times, else ends the run.
    """
    finished = []
    for a in agents:
        if a.finished or a.alive:
            continue
        code = a.proc.returncode
        a.history.append(code)
        if code == 0:
            a.finished = True
            finished.append(a)
        elif code == EXIT_WRITE_FAILED:
            raise RuntimeError(
                f"{a.name} could not write its checkpoint (disk full or "
                f"unwritable run directory); see {a.log}"
            )
        elif restart == "on-failure" and a.restarts < max_restarts:
            a.restarts += 1
            print(f"{a.name} exited with {code}; restart {a.restarts}", file=sys.stderr)
            a.start()
        else:
            raise RuntimeError(f"{a.name} exited with {code}; see {a.log}")
    return finished
