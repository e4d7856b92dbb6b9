"""Opening Zenoh sessions: the one place a process turns its options into a zenoh.Config.

The world server's session is the router; agents and the observer are clients (peer mode
would build a full mesh). Defaults are safe for one host: listen and connect on loopback,
multicast scouting off (MIDDLEWARE.md: on by default). Every node sets shared memory off and
the low-latency transport with QoS off (measured: +15-40 % lockstep throughput at 64+ robots;
the two options must match on every node). Several hosts: pass ``--listen`` / ``--connect``
endpoints, or a zenoh json5 file (``deploy/zenoh/*.json5``) whose settings win.

Each process runs zenoh's tasks on one runtime of one thread (`ONE_RUNTIME`), unless its
environment sets ``ZENOH_RUNTIME``: by default zenoh starts five tokio runtimes, rx (two
threads), tx, acc, app and net, and a message received crosses several of them (the thread
whose I/O driver saw the socket ready wakes the rx runtime's, which wakes the reader), each
hop a wake-up that costs 100-150 us of this VM's time when the cores are busy. One runtime:
lockstep swarms tick 3-35% faster, their null ceilings 13-54% (docs/results/benchmarks.md,
"ZENOH_RUNTIME").
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import json
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, NoReturn

import zenoh

from swarm_protocol import codec
from swarm_protocol.errors import ConfigError, MessageError
from swarm_protocol.keys import Keys
from swarm_protocol.messages import ServedConfig
from swarm_protocol.served import agree, served

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# zenoh's runtimes, in the RON syntax of its ZENOH_RUNTIME variable (zenoh-runtime's
# `RuntimeParam`: worker_threads, max_blocking_threads, handover): every role handed over to
# the application runtime, whose default is one worker thread
RUNTIME_ENV = "ZENOH_RUNTIME"
ONE_RUNTIME = (
    "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))"
)
DEFAULT_CONNECT_TIMEOUT_S = 60.0
# a node still running this long after its stop signal is stuck (`on_stop`); the launcher's
# own grace before SIGKILL is shorter (operations.processes.stop_all: 10 s)
STOP_GRACE_S = 20.0
log = logging.getLogger(__name__)
Role = Literal["router", "client"]


@dataclass(frozen=True)
class SessionOptions:
    role: Role
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None
    lease_ms: int | None = None  # an agent announces a short lease so a freeze is seen fast
    # a client retries until then: the order in which hosts start does not matter
    connect_timeout_s: float = 0.0
    extra: dict[str, str] = field(default_factory=dict)  # raw json5 inserts, for tests


def node_parser(prog: str, doc: str | None, *, role: Role) -> argparse.ArgumentParser:
    """The command line every node shares: ``--run-id``, ``--log-level`` and the zenoh
    options of its role; the node adds its own."""
    p = argparse.ArgumentParser(
        prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--run-id", required=True)
    p.add_argument("--log-level", default="INFO")
    add_arguments(p, role=role)
    return p


def setup_logging(level: str, name: str) -> None:
    """Log lines on stderr, stamped and named (the launcher keeps one log file per node)."""
    logging.basicConfig(
        level=level, stream=sys.stderr, format=f"%(asctime)s {name} %(levelname)s %(message)s"
    )


def on_stop(stop: Callable[[], None]) -> None:
    """SIGINT and SIGTERM call `stop` (in the main thread, between two of its bytecodes, as
    Python runs signal handlers), and bound the stop that follows: a node that has not exited
    `STOP_GRACE_S` after the signal prints every thread's stack on stderr and exits with
    status 1 (`faulthandler.dump_traceback_later`, whose watchdog is a C thread: it fires
    even if the main thread never gives the interpreter back). A node started by hand then
    ends on Ctrl-C as one started by the launcher does, and says where it was stuck."""

    def handler(signum: int, frame: object) -> None:
        faulthandler.dump_traceback_later(STOP_GRACE_S, exit=True)
        stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def exit_now(code: int) -> NoReturn:
    """The end of a node's process, with status `code`, once the node has closed its files
    and its session: logging and the standard streams flushed, then `os._exit`, without the
    interpreter's finalization.

    That finalization collects every module's objects (numba's and zenoh's among them; gdb
    finds the main thread in `finalize_modules`' garbage collection) and waits for zenoh's
    callback threads, which are not daemons. A world server's exit after its SIGINT took a
    median 0.16 s with it and 0.03 s without on an idle machine, 0.26 s and 0.06 s beside two
    busy loops, and up to 2.5 s with it on a machine running five swarms' tests. And in a CI
    run, and once in some 230 stops of a loop beside busy processes, a world server was still
    alive 20-30 s after the SIGINT that ends its serve loop, its zenoh callback threads still
    waiting for samples (its main thread's stack was not captured; MIDDLEWARE.md: such a
    thread keeps a process from exiting). Nothing is left for finalization to do: every file
    a node writes is closed by then."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        # a closed or broken stream: nothing more can be said on it
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(code)


def add_arguments(parser: argparse.ArgumentParser, *, role: Role) -> None:
    g = parser.add_argument_group("zenoh")
    if role == "router":
        g.add_argument(
            "--listen",
            action="append",
            default=None,
            metavar="ENDPOINT",
            help=f"endpoint to listen on (default {DEFAULT_ENDPOINT}); repeatable",
        )
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"router endpoint to connect to (default {DEFAULT_ENDPOINT}); repeatable"
        if role == "client"
        else "other routers to connect to",
    )
    g.add_argument(
        "--zenoh-config",
        type=Path,
        default=None,
        metavar="FILE.json5",
        help="a zenoh config file (for several hosts, TLS, access control)",
    )
    if role == "client":
        parser.add_argument(
            "--config",
            type=Path,
            default=None,
            help="the run's config.toml, checked against the one the world serves (default: "
            "the world's)",
        )
        g.add_argument(
            "--connect-timeout",
            type=float,
            default=DEFAULT_CONNECT_TIMEOUT_S,
            metavar="SECONDS",
            help="keep trying to reach the router this long, logging each try "
            f"(default {DEFAULT_CONNECT_TIMEOUT_S:.0f}; 0: one try)",
        )


def options_from_args(
    args: argparse.Namespace, *, role: Role, lease_ms: int | None = None
) -> SessionOptions:
    listen = tuple(getattr(args, "listen", None) or ())
    connect = tuple(args.connect or ())
    timeout = float(getattr(args, "connect_timeout", 0.0) or 0.0)
    if timeout < 0:
        raise ValueError(f"--connect-timeout must be >= 0, got {timeout}")
    return SessionOptions(
        role, listen, connect, args.zenoh_config, lease_ms, connect_timeout_s=timeout
    )


def build_config(opts: SessionOptions) -> zenoh.Config:
    cfg = zenoh.Config.from_file(str(opts.config_file)) if opts.config_file else zenoh.Config()
    own_file = opts.config_file is not None
    cfg.insert_json5("mode", json.dumps(opts.role))
    if opts.role == "router":
        if opts.listen or not own_file:
            cfg.insert_json5(
                "listen/endpoints", json.dumps(list(opts.listen or [DEFAULT_ENDPOINT]))
            )
        if opts.connect or not own_file:
            cfg.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
    else:
        if opts.connect or not own_file:
            cfg.insert_json5(
                "connect/endpoints", json.dumps(list(opts.connect or [DEFAULT_ENDPOINT]))
            )
        if not own_file:
            cfg.insert_json5("listen/endpoints", "[]")
    if not own_file:
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/gossip/enabled", "false")
        cfg.insert_json5("transport/shared_memory/enabled", "false")
        cfg.insert_json5("transport/unicast/qos/enabled", "false")
        cfg.insert_json5("transport/unicast/lowlatency", "true")
    if opts.lease_ms is not None:
        cfg.insert_json5("transport/link/tx/lease", str(int(opts.lease_ms)))
    for key, value in opts.extra.items():
        cfg.insert_json5(key, value)
    return cfg


def _where(opts: SessionOptions) -> str:
    if opts.listen or opts.connect or opts.config_file is None:
        verb = "on" if opts.role == "router" else "to"
        return f"{verb} " + ", ".join(opts.listen or opts.connect or (DEFAULT_ENDPOINT,))
    return f"with {opts.config_file}"


def use_one_runtime() -> str:
    """Set ``ZENOH_RUNTIME`` to `ONE_RUNTIME` unless the environment sets it already; return
    what zenoh will read. Zenoh reads it once, when it first starts a runtime (the first
    session a process opens): this is called before, by `open_session`. Children started
    afterwards inherit it."""
    if not os.environ.get(RUNTIME_ENV):
        os.environ[RUNTIME_ENV] = ONE_RUNTIME
    return os.environ[RUNTIME_ENV]


def open_session(opts: SessionOptions) -> zenoh.Session:
    """Open a session; a failure names the endpoints it tried. A client whose router is not
    there yet tries again every second until ``connect_timeout_s``, logging each try. Zenoh's
    runtimes are `use_one_runtime`'s; a ``ZENOH_RUNTIME`` zenoh cannot read is a
    `ValueError` that names it."""
    runtime = use_one_runtime()
    config = build_config(opts)
    deadline = time.monotonic() + opts.connect_timeout_s
    tries = 0
    while True:
        tries += 1
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            left = deadline - time.monotonic()
            if opts.role == "router" or left <= 0:
                gave_up = (
                    f" (gave up after {tries} tries in {opts.connect_timeout_s:.0f} s: is the "
                    f"world server running there, and the port open?)"
                    if tries > 1
                    else ""
                )
                raise ConnectionError(
                    f"zenoh could not open a {opts.role} session {_where(opts)}: {exc}{gave_up}"
                ) from None
            log.warning(
                "no router reachable %s yet (try %d: %s); trying again for %.0f s more",
                _where(opts),
                tries,
                str(exc).strip().splitlines()[0] if str(exc).strip() else "no answer",
                left,
            )
            time.sleep(min(1.0, max(0.05, left)))
            config = build_config(opts)  # a zenoh.Config is consumed by zenoh.open
        except BaseException as exc:  # a Rust panic (pyo3's PanicException) is one
            if type(exc).__name__ != "PanicException" or runtime == ONE_RUNTIME:
                raise
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ValueError(
                f"zenoh failed opening a session with {RUNTIME_ENV}={runtime!r} in the "
                f"environment (its fields: worker_threads, max_blocking_threads, handover): "
                f"{first}"
            ) from None


# -- the run's config, served by the world (swarm_protocol.served) ---------------------------
def serve_config(session: zenoh.Session, keys: Keys, tables: dict[str, Any]):
    """The world's side: a queryable that answers with `tables` (keep it: undeclare at exit)."""
    payload = codec.encode(served(tables))

    def answer(query: zenoh.Query) -> None:
        query.reply(keys.world_config, payload)

    return session.declare_queryable(keys.world_config, answer)


def fetch_config(
    session: zenoh.Session, keys: Keys, timeout_s: float, *, where: str = ""
) -> ServedConfig:
    """The world's config, asked every second until `timeout_s`; a `ConfigError` saying why
    if no world of this run answers by then."""
    deadline = time.monotonic() + timeout_s
    tries = 0
    while True:
        tries += 1
        for reply in session.get(keys.world_config, timeout=2.0):
            if reply.ok is None:
                continue
            try:
                msg = codec.decode(reply.ok.payload.to_bytes(), "config")
            except MessageError as err:
                log.warning("dropped the world's config answer: %s", err)
                continue
            log.info("the world's config %s", msg.sha256[:12])
            return msg
        left = deadline - time.monotonic()
        if left <= 0:
            raise ConfigError(
                f"no world of run {keys.run_id!r} answered {keys.world_config}{where} after "
                f"{tries} tries in {timeout_s:.0f} s: is its world server running, with this "
                f"--run-id?"
            )
        log.warning(
            "no world of run %r answers %s yet (try %d); asking again for %.0f s more",
            keys.run_id,
            keys.world_config,
            tries,
            left,
        )
        time.sleep(min(1.0, max(0.05, left)))


def run_config(
    session: zenoh.Session, keys: Keys, mine: dict[str, Any] | None, args: argparse.Namespace
) -> tuple[dict[str, Any], str]:
    """A client's config: the world's (fetched until ``--connect-timeout``), which its own
    ``--config`` tables `mine`, if given, must equal; and the name of its source for errors."""
    world = fetch_config(session, keys, args.connect_timeout)
    tables = agree(mine, world, source=str(args.config))
    return tables, f"the world's config {world.sha256[:12]}"
