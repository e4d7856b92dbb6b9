"""Opening Zenoh sessions: the one place a process turns its options into a zenoh.Config.

The world server's session is the router; agents and the observer are clients (peer mode
would build a full mesh). Defaults are safe for one host: listen and connect on loopback,
multicast scouting off (MIDDLEWARE.md: on by default). Every node sets shared memory off and
the low-latency transport with QoS off (measured: +15-40 % lockstep throughput at 64+ robots;
the two options must match on every node). Several hosts: pass ``--listen`` / ``--connect``
endpoints, or a zenoh json5 file (``deploy/zenoh/*.json5``) whose settings win.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
Role = Literal["router", "client"]


@dataclass(frozen=True)
class SessionOptions:
    role: Role
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None
    lease_ms: int | None = None  # an agent announces a short lease so a freeze is seen fast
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


def options_from_args(
    args: argparse.Namespace, *, role: Role, lease_ms: int | None = None
) -> SessionOptions:
    listen = tuple(getattr(args, "listen", None) or ())
    connect = tuple(args.connect or ())
    return SessionOptions(role, listen, connect, args.zenoh_config, lease_ms)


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


def open_session(opts: SessionOptions) -> zenoh.Session:
    """Open a session; a failure names the endpoints it tried."""
    try:
        return zenoh.open(build_config(opts))
    except zenoh.ZError as exc:
        if opts.listen or opts.connect or opts.config_file is None:
            where = "on " + ", ".join(opts.listen or opts.connect or (DEFAULT_ENDPOINT,))
        else:
            where = f"with {opts.config_file}"
        raise ConnectionError(
            f"zenoh could not open a {opts.role} session {where}: {exc}"
        ) from None
