"""``python -m experiments secure N --out DIR``: a secured Zenoh deployment for N agents.

Writes, for N agents of K robots each (``--robots-per-agent``; agent i is ``agent-<iK>``
hosting robots ``iK .. iK + K - 1``, as the launcher names them):

- ``credentials.txt``: the router's user/password dictionary (``user:password`` lines, random
  passwords) for ``world``, ``observer``, ``monitor`` (the launcher's status reader) and
  every agent;
- ``world.json5`` (the router: TLS listener, user/password authentication, the access-control
  list) and ``agent-<i>.json5``, ``observer.json5``, ``monitor.json5`` (clients: TLS with the CA,
  their own credentials);
- ``agents.json``: which robots each agent may host (`swarm_protocol.grants`), for the world
  server's own check (``--grants``) and the launcher;
- ``endpoint.txt``: where the agents connect;
- with ``--test-certs``, a throwaway CA and server certificate made with openssl (IP SAN for
  the host) in ``certs/``, for tests and trials only.

Every file that holds a password or a private key is created with mode 600 (never wider, not
even for a moment), and the launcher refuses a secured run whose secret files are readable by
group or others (`check_secret_modes`).

The access-control list denies by default. An agent may declare exactly one liveliness token,
the one naming its own robots, publish only on its own act key and its robots' eval, sms and
clusters keys, and receive only its own senses, the sms tables and the observer's progress. Only the
world publishes senses (the world is the router: its messages leave through the egress rules
of the clients they reach). The observer and the monitor only read. The README's security
section gives the threat model.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import stat
import subprocess
from pathlib import Path

from swarm_protocol.errors import ConfigError
from swarm_protocol.grants import Grants
from swarm_protocol.keys import agent_plan

ALL = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
GRANTS_FILE = "agents.json"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "secure",
        help="write a TLS + password + ACL Zenoh deployment",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("agents", type=int, help="N, the number of agents (agent-0, agent-K, ...)")
    p.add_argument(
        "--robots-per-agent", type=int, default=1, metavar="K", help="robots each agent hosts"
    )
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--host", default="127.0.0.1", help="the world server's address")
    p.add_argument("--port", type=int, default=7447)
    p.add_argument("--ca", type=Path, default=None, help="CA certificate (PEM)")
    p.add_argument("--cert", type=Path, default=None, help="server certificate (PEM)")
    p.add_argument("--key", type=Path, default=None, help="server private key (PEM)")
    p.add_argument(
        "--test-certs",
        action="store_true",
        help="make a throwaway CA and server certificate with openssl",
    )
    p.set_defaults(run=run)


def rule(rule_id: str, messages: list[str], flows: list[str], keys: list[str]) -> dict:
    return {
        "id": rule_id,
        "permission": "allow",
        "messages": messages,
        "flows": flows,
        "key_exprs": keys,
    }


def agent_rules(agent_id: str, robots: tuple[int, ...]) -> list[dict]:
    """What `agent_id`'s credentials may do, and nothing more."""
    a = agent_id
    ids = ",".join(str(r) for r in robots)
    own = [f"swarm/*/agent/{a}/act"]
    for r in robots:
        own += [
            f"swarm/*/robot/{r}/eval",
            f"swarm/*/robot/{r}/sms",
            f"swarm/*/robot/{r}/clusters",
        ]
    return [
        rule(f"{a}-publish", ["put"], ["ingress"], own),
        # a client's publisher sends only once told that someone subscribes; the world and
        # the observer subscribe with wildcards, whose declarations flow out to the agent
        rule(
            f"{a}-publish-interest",
            ["declare_subscriber"],
            ["egress"],
            [
                "swarm/*/agent/*/act",
                "swarm/*/robot/*/eval",
                "swarm/*/robot/*/sms",
                "swarm/*/robot/*/clusters",
            ],
        ),
        # exactly its own token: the world takes the robot ids an agent hosts from it
        rule(f"{a}-token", ["liveliness_token"], ["ingress"], [f"swarm/*/alive/agent/{a}/{ids}"]),
        rule(
            f"{a}-subscribe",
            ["declare_subscriber"],
            ["ingress"],
            [f"swarm/*/agent/{a}/sense", "swarm/*/robot/*/sms", "swarm/*/observer/progress"],
        ),
        rule(
            f"{a}-watch",
            ["declare_liveliness_subscriber"],
            ["ingress"],
            ["swarm/*/alive/observer"],
        ),
        rule(
            f"{a}-receive",
            ["put"],
            ["egress"],
            [f"swarm/*/agent/{a}/sense", "swarm/*/robot/*/sms", "swarm/*/observer/progress"],
        ),
        rule(f"{a}-receive-token", ["liveliness_token"], ["egress"], ["swarm/*/alive/observer"]),
        *config_rules(a),
    ]


def config_rules(who: str) -> list[dict]:
    """Ask the world for the run's config (``world/config``), and hear its answer."""
    key = ["swarm/*/world/config"]
    return [
        rule(f"{who}-config-query", ["query"], ["ingress"], key),
        rule(f"{who}-config-reply", ["reply", "declare_queryable"], ["egress"], key),
    ]


def access_control(plan: dict[str, tuple[int, ...]]) -> dict:
    rules = [
        rule("world", ALL, ["ingress", "egress"], ["swarm/**"]),
        rule(
            "read-all",
            ["declare_subscriber", "declare_liveliness_subscriber"],
            ["ingress"],
            ["swarm/**"],
        ),
        rule("receive-all", ["put", "delete", "liveliness_token"], ["egress"], ["swarm/**"]),
        rule("observer-token", ["liveliness_token"], ["ingress"], ["swarm/*/alive/observer"]),
        rule("observer-progress", ["put"], ["ingress"], ["swarm/*/observer/progress"]),
        rule(
            "observer-progress-interest",
            ["declare_subscriber"],
            ["egress"],
            ["swarm/*/observer/progress"],
        ),
        *config_rules("observer"),
    ]
    subjects = [
        {"id": "world", "usernames": ["world"]},
        {"id": "observer", "usernames": ["observer"]},
        {"id": "monitor", "usernames": ["monitor"]},
    ]
    policies = [
        {"id": "world", "rules": ["world"], "subjects": ["world"]},
        {
            "id": "observer",
            "rules": [
                "read-all",
                "receive-all",
                "observer-token",
                "observer-progress",
                "observer-progress-interest",
                "observer-config-query",
                "observer-config-reply",
            ],
            "subjects": ["observer"],
        },
        {"id": "monitor", "rules": ["read-all", "receive-all"], "subjects": ["monitor"]},
    ]
    for a, robots in plan.items():
        own = agent_rules(a, robots)
        rules += own
        subjects.append({"id": a, "usernames": [a]})
        policies.append({"id": a, "subjects": [a], "rules": [r["id"] for r in own]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def write_secret(path: Path, text: str) -> None:
    """Write `text` to `path` with mode 600 from the moment the file exists (no window in
    which another local user could open it), and 600 if it existed with a wider mode."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        os.fchmod(fh.fileno(), 0o600)
        fh.write(text)


def make_test_certs(directory: Path, host: str) -> tuple[Path, Path, Path]:
    """A throwaway CA and a v3 server certificate for `host` (IP SAN), via openssl."""
    directory.mkdir(parents=True, exist_ok=True)
    directory.chmod(0o700)
    ca_key, ca, key, csr, cert = (
        directory / n for n in ("ca.key", "ca.pem", "server.key", "server.csr", "server.pem")
    )
    ext = directory / "server.ext"
    ext.write_text(
        f"subjectAltName=IP:{host}\nextendedKeyUsage=serverAuth\n"
        "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n"
    )

    def ssl(*args: str) -> None:
        # umask 077: openssl creates the private keys without group or other bits
        subprocess.run(
            ["openssl", *args],
            check=True,
            capture_output=True,
            timeout=60,
            preexec_fn=lambda: os.umask(0o077),
        )

    subject = "/CN=curiosity-swarm test CA"
    ssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(ca_key), "-out", str(ca),
        "-days", "30", "-subj", subject)  # fmt: skip
    ssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(csr),
        "-subj", "/CN=world")  # fmt: skip
    ssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key),
        "-CAcreateserial", "-out", str(cert), "-days", "30", "-extfile", str(ext))  # fmt: skip
    for private in (ca_key, key):
        private.chmod(0o600)
    for public in (ca, cert):
        public.chmod(0o644)
    return ca, cert, key


def write(
    out: Path,
    plan: dict[str, tuple[int, ...]],
    *,
    host: str,
    port: int,
    ca: Path,
    cert: Path,
    key: Path,
) -> dict[str, Path]:
    """Write the deployment for the agents of `plan` (agent id -> its robots)."""
    out.mkdir(parents=True, exist_ok=True)
    users = ["world", "observer", "monitor", *plan]
    passwords = {u: secrets.token_urlsafe(18) for u in users}
    creds = out / "credentials.txt"
    write_secret(creds, "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    endpoint = f"tls/{host}:{port}"
    common = {
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "shared_memory": {"enabled": False},
            "unicast": {"lowlatency": True, "qos": {"enabled": False}},
        },
    }
    world = {
        **common,
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "connect": {"endpoints": []},
        "access_control": access_control(plan),
    }
    world["transport"] = {
        **common["transport"],
        "auth": {
            "usrpwd": {
                "user": "world",
                "password": passwords["world"],
                "dictionary_file": str(creds.resolve()),
            }
        },
        "link": {
            "tls": {
                "listen_certificate": str(cert.resolve()),
                "listen_private_key": str(key.resolve()),
                "root_ca_certificate": str(ca.resolve()),
            }
        },
    }
    paths = {"world": out / "world.json5"}
    write_secret(paths["world"], json.dumps(world, indent=2))
    for user in users[1:]:
        client = {
            **common,
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "listen": {"endpoints": []},
        }
        client["transport"] = {
            **common["transport"],
            "auth": {"usrpwd": {"user": user, "password": passwords[user]}},
            "link": {"tls": {"root_ca_certificate": str(ca.resolve())}},
        }
        paths[user] = out / f"{user}.json5"
        write_secret(paths[user], json.dumps(client, indent=2))
    k = len(next(iter(plan.values())))
    (out / GRANTS_FILE).write_text(Grants(plan, k).to_json() + "\n")
    (out / "endpoint.txt").write_text(endpoint + "\n")
    return paths


def secret_files(directory: Path) -> list[Path]:
    """The files of a deployment directory that hold a password or a private key: the
    credentials, every zenoh config (each holds its user's password), the private keys under
    it and the router's private key wherever world.json5 points."""
    directory = Path(directory)
    found = [directory / "credentials.txt", *sorted(directory.glob("*.json5"))]
    found += sorted(directory.glob("**/*.key"))
    world = directory / "world.json5"
    if world.exists():
        try:
            tls = json.loads(world.read_text())["transport"]["link"]["tls"]
            found.append(Path(tls["listen_private_key"]))
        except (ValueError, KeyError, TypeError):
            pass  # not one of ours: the router will say what it thinks of it
    unique = dict.fromkeys(p.resolve() for p in found if p.exists())
    return list(unique)


def check_secret_modes(directory: Path) -> None:
    """Refuse a deployment whose secret files group or others may read (or write)."""
    for path in secret_files(directory):
        check_private(path)


def check_private(path: Path) -> None:
    mode = stat.S_IMODE(Path(path).stat().st_mode)
    if mode & 0o077:
        raise ConfigError(
            f"{path} holds a password or a private key but has mode {mode:03o}: group or "
            f"others can read it. Restrict it (chmod 600 {path}) before a secured run."
        )


def run(args: argparse.Namespace) -> int:
    if args.agents < 1 or args.robots_per_agent < 1:
        raise ConfigError("N and --robots-per-agent must be >= 1")
    plan = agent_plan(args.agents, args.robots_per_agent)
    if args.test_certs:
        ca, cert, key = make_test_certs(args.out / "certs", args.host)
    elif args.ca and args.cert and args.key:
        ca, cert, key = args.ca, args.cert, args.key
        for given in (ca, cert, key):
            if not given.is_file():
                raise ConfigError(f"{given}: no such file")
        check_private(key)  # the launcher would refuse it later: say so now
    else:
        raise ConfigError("give --ca, --cert and --key (PEM files), or --test-certs")
    paths = write(args.out, plan, host=args.host, port=args.port, ca=ca, cert=cert, key=key)
    print(f"wrote {len(paths)} zenoh configs, credentials.txt and {GRANTS_FILE} in {args.out}")
    return 0
