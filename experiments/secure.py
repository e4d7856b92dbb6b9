"""``python -m experiments secure N --out DIR``: a secured Zenoh deployment for N robots.

Writes, for one agent per robot:

- ``credentials.txt``: the router's user/password dictionary (``user:password`` lines, random
  passwords) for ``world``, ``observer``, ``monitor`` (the launcher's status reader) and
  ``agent-<i>``;
- ``world.json5`` (the router: TLS listener, user/password authentication, the access-control
  list) and ``agent-<i>.json5``, ``observer.json5``, ``monitor.json5`` (clients: TLS with the CA,
  their own credentials);
- with ``--test-certs``, a throwaway CA and server certificate made with openssl (IP SAN for
  the host), for tests and trials only.

The access-control list denies by default. Agent i may publish only on its own act, eval and
sms keys and declare only its own liveliness token; it may subscribe to its own sense key,
the sms tables and the observer's token. Only the world publishes senses (the world is the
router: its messages leave through the egress rules of the clients they reach). The
observer and the monitor only read. See the README's "Operations" section for deploying with
real certificates.
"""

from __future__ import annotations

import argparse
import json
import secrets
import subprocess
from pathlib import Path

from swarm_protocol.errors import ConfigError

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


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "secure",
        help="write a TLS + password + ACL Zenoh deployment",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("robots", type=int, help="N: agents agent-0 .. agent-(N-1), one robot each")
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


def access_control(robots: int) -> dict:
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
            ],
            "subjects": ["observer"],
        },
        {"id": "monitor", "rules": ["read-all", "receive-all"], "subjects": ["monitor"]},
    ]
    for i in range(robots):
        a = f"agent-{i}"
        rules += [
            rule(
                f"{a}-publish",
                ["put"],
                ["ingress"],
                [f"swarm/*/agent/{a}/act", f"swarm/*/robot/{i}/eval", f"swarm/*/robot/{i}/sms"],
            ),
            # a client's publisher sends only once told that someone subscribes; the world and
            # the observer subscribe with wildcards, whose declarations flow out to the agent
            rule(
                f"{a}-publish-interest",
                ["declare_subscriber"],
                ["egress"],
                ["swarm/*/agent/*/act", "swarm/*/robot/*/eval", "swarm/*/robot/*/sms"],
            ),
            rule(f"{a}-token", ["liveliness_token"], ["ingress"], [f"swarm/*/alive/agent/{a}/**"]),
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
            rule(
                f"{a}-receive-token", ["liveliness_token"], ["egress"], ["swarm/*/alive/observer"]
            ),
        ]
        subjects.append({"id": a, "usernames": [a]})
        policies.append(
            {
                "id": a,
                "subjects": [a],
                "rules": [
                    f"{a}-{s}"
                    for s in (
                        "publish",
                        "publish-interest",
                        "token",
                        "subscribe",
                        "watch",
                        "receive",
                        "receive-token",
                    )
                ],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def make_test_certs(directory: Path, host: str) -> tuple[Path, Path, Path]:
    """A throwaway CA and a v3 server certificate for `host` (IP SAN), via openssl."""
    directory.mkdir(parents=True, exist_ok=True)
    ca_key, ca, key, csr, cert = (
        directory / n for n in ("ca.key", "ca.pem", "server.key", "server.csr", "server.pem")
    )
    ext = directory / "server.ext"
    ext.write_text(
        f"subjectAltName=IP:{host}\nextendedKeyUsage=serverAuth\n"
        "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n"
    )

    def ssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)

    ssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        str(ca_key),
        "-out",
        str(ca),
        "-days",
        "30",
        "-subj",
        "/CN=curiosity-swarm test CA",
    )
    ssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        str(key),
        "-out",
        str(csr),
        "-subj",
        "/CN=world",
    )
    ssl(
        "x509",
        "-req",
        "-in",
        str(csr),
        "-CA",
        str(ca),
        "-CAkey",
        str(ca_key),
        "-CAcreateserial",
        "-out",
        str(cert),
        "-days",
        "30",
        "-extfile",
        str(ext),
    )
    return ca, cert, key


def write(
    out: Path, robots: int, *, host: str, port: int, ca: Path, cert: Path, key: Path
) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    users = ["world", "observer", "monitor", *(f"agent-{i}" for i in range(robots))]
    passwords = {u: secrets.token_urlsafe(18) for u in users}
    creds = out / "credentials.txt"
    creds.write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    creds.chmod(0o600)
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
        "access_control": access_control(robots),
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
    paths["world"].write_text(json.dumps(world, indent=2))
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
        paths[user].write_text(json.dumps(client, indent=2))
        paths[user].chmod(0o600)
    (out / "endpoint.txt").write_text(endpoint + "\n")
    return paths


def run(args: argparse.Namespace) -> int:
    if args.robots < 1:
        raise ConfigError("N must be >= 1")
    if args.test_certs:
        ca, cert, key = make_test_certs(args.out / "certs", args.host)
    elif args.ca and args.cert and args.key:
        ca, cert, key = args.ca, args.cert, args.key
    else:
        raise ConfigError("give --ca, --cert and --key (PEM files), or --test-certs")
    paths = write(args.out, args.robots, host=args.host, port=args.port, ca=ca, cert=cert, key=key)
    print(f"wrote {len(paths)} zenoh configs and credentials.txt in {args.out}")
    return 0
