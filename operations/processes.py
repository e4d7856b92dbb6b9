"""Starting and stopping the processes of a swarm: the one way it is done.

A `Child` is started in a session of its own (Ctrl-C reaches its parent, which stops it) and
dies with its parent however that dies (`die_with_parent`), logs to its own file, and is
stopped by pid only (`stop_all`: SIGINT, then SIGKILL after a grace period). An agent may
instead be forked by a `Spawner` (`robot_agent.spawner`), which behaves the same way to the
launcher: its log, its exit code, stopped by pid, dead with its parent. The launcher,
the swarm benchmarks and the integration tests all start processes this way.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import select
import signal
import socket
import subprocess
import sys
import threading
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
    # forked by this spawner (a ``python -m robot_agent`` command) instead of started anew
    spawner: Spawner | None = None
    pipes: bool = False  # stdin and stdout are pipes to this process (the spawner's own)

    def start(self) -> None:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        cmd = self.cmd if self.restarts == 0 or self.restart_cmd is None else self.restart_cmd
        if self.spawner is not None:
            self.proc = self.spawner.spawn(cmd, self.log)
        else:
            fh = open(self.log, "ab")  # noqa: SIM115 - the child owns it; closed when it exits
            self.proc = subprocess.Popen(
                cmd,
                stdout=subprocess.PIPE if self.pipes else fh,
                stderr=fh if self.pipes else subprocess.STDOUT,
                stdin=subprocess.PIPE if self.pipes else subprocess.DEVNULL,
                start_new_session=True,  # Ctrl-C reaches the launcher, which stops the children
                preexec_fn=die_with_parent,  # and if the launcher dies, they die with it
            )
            fh.close()
        if self.on_start is not None:
            self.on_start()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Forked:
    """An agent the spawner forked, as much of a `subprocess.Popen` as a `Child` uses: ``pid``,
    ``poll()``, ``wait(timeout)``, ``returncode``. The spawner, its parent, reports its exit
    code; should the spawner die first (its children then die by SIGTERM, `die_with_parent`),
    the code is -SIGTERM once the process is gone."""

    def __init__(self, spawner: Spawner, pid: int, parent: _Life) -> None:
        self.spawner, self.pid, self.parent = spawner, pid, parent
        self.returncode: int | None = None
        self.args = ["forked", str(pid)]
        try:
            self._pidfd: int | None = os.pidfd_open(pid)
        except (AttributeError, OSError):  # not Linux >= 5.3, or it has already gone
            self._pidfd = None

    def poll(self) -> int | None:
        if self.returncode is None:
            code = self.spawner.codes.get(self.pid)
            if code is None and self.parent.ended and self._gone():
                code = -signal.SIGTERM
            if code is not None:
                self.returncode = code
                if self._pidfd is not None:
                    os.close(self._pidfd)
                    self._pidfd = None
        return self.returncode

    def _gone(self) -> bool:
        if self._pidfd is not None:
            return bool(select.select([self._pidfd], [], [], 0)[0])
        try:
            state = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return True
        return state in ("Z", "X")

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.01)
        return self.returncode


class _Life:
    """One life of the spawner's process: once its last reply is read (`ended`), the codes of
    its children still unreported are lost with it."""

    def __init__(self) -> None:
        self.ended = False


class Spawner:
    """The launcher's side of `robot_agent.spawner`: agents forked from one process that has
    loaded the agent's code and kernels, so that they share that memory (its docstring gives
    the figures). `child` is the spawner's own process, stopped like the others, after the
    agents; if it dies, the next `spawn` starts it again."""

    def __init__(self, log: Path, *, startup_timeout_s: float = 120.0) -> None:
        self.child = Child(
            "spawner", [sys.executable, "-m", "robot_agent.spawner"], log, pipes=True
        )
        self.startup_timeout_s = startup_timeout_s
        self.codes: dict[int, int] = {}  # pid -> exit code, as the spawner reports them
        self.forked: list[Forked] = []  # every child it forked
        self._life = _Life()
        self._replies: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()

    def start(self) -> None:
        if self.child.proc is not None:
            self.child.restarts += 1
        logged = self.child.log.stat().st_size if self.child.log.exists() else 0
        self.child.start()
        self._life, self._replies = _Life(), queue.SimpleQueue()
        threading.Thread(
            target=self._read,
            args=(self.child.proc.stdout, self._replies, self._life),
            daemon=True,
        ).start()
        wait_ready(self.child, "READY", self.startup_timeout_s, after=logged)

    def _read(self, stream, replies: queue.SimpleQueue, life: _Life) -> None:
        for line in stream:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if "exited" in msg:
                self.codes[int(msg["exited"])] = int(msg["code"])
            else:
                replies.put(msg)
        life.ended = True
        replies.put(None)

    def spawn(self, cmd: list[str], log: Path) -> Forked:
        """Fork ``cmd`` (``python -m module args...``) with its output appended to `log`."""
        if len(cmd) < 3 or cmd[1] != "-m":
            raise ValueError(f"the spawner forks python -m commands, not {cmd}")
        with self._lock:
            if not self.child.alive:
                self.start()
            request = {"module": cmd[2], "argv": cmd[3:], "log": str(log.resolve())}
            stdin = self.child.proc.stdin
            try:
                stdin.write((json.dumps(request) + "\n").encode())
                stdin.flush()
                reply = self._replies.get(timeout=60)
            except (OSError, queue.Empty):
                reply = None
            if reply is None or "started" not in reply:
                why = "it ended" if reply is None else reply.get("refused")
                raise RuntimeError(
                    f"the spawner could not start {cmd[2]} ({why}); see {self.child.log}"
                )
            forked = Forked(self, int(reply["started"]), self._life)
            self.forked.append(forked)
            return forked


def agent_spawner(
    how: str, agents: list[Child], logs: Path, startup_timeout_s: float
) -> Spawner | None:
    """Under ``--agent-start fork`` (`how`), with agents to start: the spawner that forks
    them, set as each one's; None under ``exec``."""
    if how not in ("fork", "exec"):
        raise ValueError(f"agents start by fork or exec, not {how!r}")
    if how == "exec" or not agents:
        return None
    spawner = Spawner(logs / "spawner.log", startup_timeout_s=startup_timeout_s)
    for a in agents:
        a.spawner = spawner
    return spawner


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_ready(child: Child, word: str, timeout_s: float, *, after: int = 0) -> None:
    """Until `word` is in the child's log, past its first `after` bytes (a restarted child's
    log holds its last life's too)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if child.log.exists() and word.encode() in child.log.read_bytes()[after:]:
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
