"""Agent processes forked from one that has loaded the agent's code and kernels.

An agent process spends most of its memory on what every agent loads alike: numpy, zenoh,
numba and the machine code of its kernels. Started on its own (``python -m robot_agent``),
each holds a private copy: 62 MB of USS an agent in a 128-agent swarm, 8.3 GB of PSS for the
swarm with its world and observer, and a 32-agent swarm took 13 s to come up while every
agent imported numba. Forked from a process that loaded all of it once, an agent shares those
pages with its siblings until it writes to them: 16 MB of USS an agent, 2.4 GB for the same
swarm, spawner included, and the 32 agents up in 1 s. Sharing one copy of the code also keeps
more of it in the CPU's caches: one-robot swarms run at 60-68% of their Zenoh ceiling forked,
47-56% started anew (measured on this project's 2-core machine, docs/results/benchmarks.md).
The launcher starts agents this way (``--agent-start fork``, the default); ``exec`` starts
each on its own.

``python -m robot_agent.spawner`` imports the agent, loads every kernel an agent uses, freezes
what it holds out of the garbage collector's reach (``gc.freeze``: a collection would write to
every object's header and unshare its page), says READY on stderr and then serves requests,
one JSON object a line on stdin: ``{"module": "robot_agent", "argv": [...], "log": path}``. For
each it forks a child that runs the module as ``python -m module argv...`` would, in a session
of its own, with stdin from /dev/null and stdout and stderr appended to `log`, and replies on
stdout ``{"started": pid}``. When a child exits it replies ``{"exited": pid, "code": code}``,
the code as `subprocess.Popen.returncode` gives it (a signal's is negative).

It forks only while it is single-threaded (no zenoh session, no thread: a fork copies one
thread and would leave another's locks held), so it sets numpy's BLAS to one thread
(`BLAS_THREADS`), for its children too. Its children die with it (SIGTERM, as the
launcher's children die with the launcher), and it dies with the launcher. On SIGINT (the
launcher stops each agent itself, by pid), on SIGTERM or when stdin closes (the launcher is
gone: the signal is passed on to the children), it forks no more, reports its children's exits
and ends once all have, sending SIGKILL to any still running after ``--grace`` seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import json
import logging
import os
import runpy
import select
import signal
import sys
import threading
import time
import traceback

from swarm_protocol.files import die_with_parent

log = logging.getLogger("spawner")

# numpy's OpenBLAS starts a thread per core when numpy is imported, and a process with threads
# cannot fork safely: the spawner, and so its children, run BLAS on one thread (the kernels
# never call BLAS, `swarm_protocol.compiled`; an agent's few numpy products are tiny)
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
# the modules that define an agent's kernels (experiments/kernels.py adds the world's)
KERNEL_MODULES = (
    "robot_agent.activation",
    "robot_agent.agent",
    "robot_agent.controller",
    "robot_agent.entropy",
    "robot_agent.fitness.displacement",
    "robot_agent.fitness.novelty",
    "robot_agent.turn",
    "swarm_protocol.tickwire",
)
# what an agent imports and compiles, loaded once here so that every child shares it
PRELOAD = ("robot_agent.node", *KERNEL_MODULES)


def preload(modules: tuple[str, ...] = PRELOAD) -> int:
    """Import `modules` and load every kernel they define; returns how many kernels."""
    from swarm_protocol.compiled import registered

    for name in modules:
        importlib.import_module(name)
    factories = [f for f in registered() if f.python.__module__ in modules]
    for factory in factories:
        factory()
    return len(factories)


def _threads() -> int:
    """This process's threads, native ones included (a library's own threads are not in
    `threading`), where /proc tells."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _run_child(module: str, argv: list[str], log_path: str, parent: int) -> int:
    """In the forked child: become `python -m module argv...` with its output in `log_path`."""
    os.setsid()  # Ctrl-C in a terminal reaches the launcher, which stops us by pid
    die_with_parent()  # a fork does not inherit the parent-death signal
    if os.getppid() != parent:  # the spawner died before the line above
        return 1
    signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a fresh python
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    out = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(out, 1)
    os.dup2(out, 2)
    for fd in os.listdir("/proc/self/fd") if os.path.isdir("/proc/self/fd") else ():
        if int(fd) > 2:
            with contextlib.suppress(OSError):
                os.close(int(fd))
    logging.root.handlers.clear()  # the child's own logging, as a fresh process sets it up
    sys.argv = [module, *argv]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:  # the child's crash, reported as python would
        traceback.print_exc()
        code = 1
    finally:
        logging.shutdown()
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
    return code


class Spawner:
    def __init__(self, grace_s: float) -> None:
        self.grace_s = grace_s
        self.children: set[int] = set()
        self.stopping = False
        self._stop_by = float("inf")
        self._buffer = b""

    def reply(self, message: dict) -> None:
        sys.stdout.write(json.dumps(message) + "\n")
        sys.stdout.flush()

    def stop(self, signum: int = signal.SIGTERM, frame: object = None) -> None:
        """Fork no more; end once every child has. SIGINT comes from the launcher, which stops
        each child itself; SIGTERM (the launcher died) or the end of stdin is passed on."""
        if self.stopping:
            return
        self.stopping = True
        self._stop_by = time.monotonic() + self.grace_s
        if signum == signal.SIGINT:
            return
        for pid in self.children:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
                os.kill(pid, signal.SIGCONT)

    def spawn(self, request: dict) -> None:
        module, argv, log_path = request["module"], request["argv"], request["log"]
        if not (
            isinstance(module, str)
            and isinstance(log_path, str)
            and isinstance(argv, list)
            and all(isinstance(a, str) for a in argv)
        ):
            raise ValueError("module and log must be strings and argv a list of strings")
        threads = _threads()
        if threads != 1:
            raise RuntimeError(
                f"the spawner runs {threads} threads: it cannot fork (a library it loaded "
                "started a thread; --agent-start exec starts agents without it)"
            )
        sys.stdout.flush()
        sys.stderr.flush()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                code = _run_child(module, argv, log_path, parent)
            finally:
                os._exit(code)
        self.children.add(pid)
        self.reply({"started": pid})

    def reap(self) -> None:
        while self.children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                self.children.clear()
                return
            if pid == 0:
                return
            self.children.discard(pid)
            self.reply({"exited": pid, "code": os.waitstatus_to_exitcode(status)})

    def requests(self, timeout_s: float) -> list[dict]:
        """The requests that came on stdin within `timeout_s`; stdin's end stops the spawner."""
        ready, _, _ = select.select([0], [], [], timeout_s)
        if not ready:
            return []
        chunk = os.read(0, 65536)
        if not chunk:
            self.stop()
            return []
        self._buffer += chunk
        *lines, self._buffer = self._buffer.split(b"\n")
        out = []
        for line in lines:
            if not line.strip():
                continue
            try:
                request = json.loads(line)
                if not isinstance(request, dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                self.reply({"refused": f"not a request ({exc}): {line[:80]!r}"})
                continue
            out.append(request)
        return out

    def serve(self) -> None:
        while True:
            self.reap()
            if self.stopping:
                if not self.children:
                    return
                if time.monotonic() > self._stop_by:
                    for pid in self.children:
                        with contextlib.suppress(ProcessLookupError):
                            os.kill(pid, signal.SIGKILL)
                    self._stop_by = float("inf")
                time.sleep(0.02)
                continue
            for request in self.requests(0.02):
                if self.stopping:
                    self.reply({"refused": "the spawner is stopping"})
                    continue
                try:
                    self.spawn(request)
                except (KeyError, ValueError, RuntimeError, OSError) as exc:
                    self.reply({"refused": f"{type(exc).__name__}: {exc}"})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser("python -m robot_agent.spawner", description=__doc__)
    p.add_argument(
        "--grace", type=float, default=15.0, help="seconds from SIGINT to SIGKILL of children"
    )
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(
        level=args.log_level,
        stream=sys.stderr,
        format="%(asctime)s spawner %(levelname)s %(message)s",
    )
    spawner = Spawner(args.grace)
    signal.signal(signal.SIGINT, spawner.stop)
    signal.signal(signal.SIGTERM, spawner.stop)
    for name in BLAS_THREADS:  # numpy's BLAS would start its threads at import (see above)
        os.environ.setdefault(name, "1")
    t0 = time.perf_counter()
    kernels = preload()
    gc.collect()
    gc.freeze()
    log.info(
        "READY: the agent and its %d kernels loaded in %.1f s", kernels, time.perf_counter() - t0
    )
    spawner.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
