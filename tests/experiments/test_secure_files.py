"""The secured deployment's files: secrets private from creation, loose modes refused."""

import json
import os

import pytest

from operations.secure import access_control, check_secret_modes, secret_files, write_secret
from swarm_protocol.errors import ConfigError
from swarm_protocol.keys import agent_plan


def test_a_secret_is_private_even_if_the_file_was_readable(tmp_path):
    path = tmp_path / "credentials.txt"
    path.write_text("old")
    path.chmod(0o644)
    old = os.umask(0)  # a permissive umask changes nothing
    try:
        write_secret(path, "world:pw\n")
        write_secret(tmp_path / "new.json5", "{}")
    finally:
        os.umask(old)
    assert path.read_text() == "world:pw\n"
    assert (path.stat().st_mode & 0o777) == 0o600
    assert ((tmp_path / "new.json5").stat().st_mode & 0o777) == 0o600


def test_loose_modes_are_refused_naming_the_file(tmp_path):
    key = tmp_path / "elsewhere" / "server.key"
    key.parent.mkdir()
    key.write_text("KEY")
    key.chmod(0o600)
    world = {"transport": {"link": {"tls": {"listen_private_key": str(key)}}}}
    write_secret(tmp_path / "world.json5", json.dumps(world))
    write_secret(tmp_path / "credentials.txt", "world:pw\n")
    (tmp_path / "agents.json").write_text("{}")  # no secret: any mode
    assert set(secret_files(tmp_path)) == {
        (tmp_path / "world.json5").resolve(),
        (tmp_path / "credentials.txt").resolve(),
        key.resolve(),
    }
    check_secret_modes(tmp_path)
    key.chmod(0o604)
    with pytest.raises(ConfigError, match="mode 604") as err:
        check_secret_modes(tmp_path)
    assert str(key.resolve()) in str(err.value)


def test_each_agent_may_declare_exactly_its_own_token():
    acl = access_control(agent_plan(2, 3))
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["agent-3-token"]["key_exprs"] == ["swarm/*/alive/agent/agent-3/3,4,5"]
    assert rules["agent-3-publish"]["key_exprs"] == [
        "swarm/*/agent/agent-3/act",
        *(f"swarm/*/robot/{r}/{k}" for r in (3, 4, 5) for k in ("eval", "sms", "clusters")),
    ]
    assert acl["default_permission"] == "deny"
    policies = {p["id"]: p["rules"] for p in acl["policies"]}
    assert all(r.startswith("agent-0-") for r in policies["agent-0"])
