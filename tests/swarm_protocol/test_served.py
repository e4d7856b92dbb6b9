"""The run's config served by the world: fetched, hashed, compared key by key."""

import pytest

from swarm_protocol import codec
from swarm_protocol import node as znode
from swarm_protocol.errors import ConfigError, MessageError
from swarm_protocol.keys import Keys
from swarm_protocol.messages import ServedConfig, config_hash
from swarm_protocol.node import fetch_config, serve_config
from swarm_protocol.served import agree, differences, served, setting

TABLES = {
    "run": {"evaluations": 5, "steps": 300, "protocol": "embodied"},
    "world": {"arena": "hard", "mode": "shared"},
    "swarm": {"fitness": "novelty", "clock": "lockstep"},
}


def test_differences_name_every_key_that_differs_and_only_those():
    mine = {
        "run": {"evaluations": 3, "steps": 300, "protocol": "embodied", "seed": 1},
        "world": {"arena": "hard"},
        "swarm": {"fitness": "novelty", "clock": "lockstep"},
    }
    assert differences(mine, TABLES) == [
        "run.evaluations: 3 here, 5 in the world's",
        "run.seed: 1 here, absent from the world's",
        "world.mode: absent here, 'shared' in the world's",
    ]
    assert differences(TABLES, TABLES) == []
    assert differences({"a": {"x": 1}}, {"a": {"x": 1.0}}) == []  # the same number
    assert differences({"a": {"x": True}}, {"a": {"x": 1}}) != []  # not the same value


def test_the_hash_depends_on_the_tables_not_on_their_order():
    shuffled = {k: dict(reversed(list(v.items()))) for k, v in reversed(list(TABLES.items()))}
    assert config_hash(shuffled) == config_hash(TABLES)
    changed = {**TABLES, "run": {**TABLES["run"], "steps": 301}}
    assert config_hash(changed) != config_hash(TABLES)


def test_a_served_config_round_trips_and_a_tampered_one_is_dropped():
    msg = served(TABLES)
    assert codec.decode(codec.encode(msg), "config") == msg
    forged = ServedConfig({**TABLES, "run": {"evaluations": 1}}, msg.sha256)
    with pytest.raises(MessageError, match="hash does not match"):
        codec.decode(codec.encode(forged), "config")


def test_a_node_with_its_own_differing_config_refuses_naming_the_keys():
    mine = {**TABLES, "run": {**TABLES["run"], "evaluations": 3}}
    with pytest.raises(ConfigError, match=r"run.evaluations: 3 here, 5 in the world's") as err:
        agree(mine, served(TABLES), source="agents/config.toml")
    assert "agents/config.toml differs" in str(err.value) and "1 key(s)" in str(err.value)
    assert agree(None, served(TABLES), source="-") == TABLES
    assert agree(dict(TABLES), served(TABLES), source="-") == TABLES


def test_settings_come_from_the_config_and_a_command_line_must_agree():
    assert setting(TABLES, "swarm", "fitness", None, option="--fitness") == "novelty"
    assert setting(TABLES, "swarm", "fitness", "novelty", option="--fitness") == "novelty"
    with pytest.raises(ConfigError, match="--fitness curiosity differs"):
        setting(TABLES, "swarm", "fitness", "curiosity", option="--fitness")
    with pytest.raises(ConfigError, match="give --fitness"):
        setting({}, "swarm", "fitness", None, option="--fitness")
    assert setting({}, "swarm", "fitness", "curiosity", option="--fitness") == "curiosity"


def test_a_client_fetches_the_config_the_world_serves():
    from operations.processes import free_port

    keys = Keys("served")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = znode.open_session(znode.SessionOptions("router", listen=(endpoint,)))
    queryable = serve_config(router, keys, TABLES)
    client = znode.open_session(znode.SessionOptions("client", connect=(endpoint,)))
    try:
        got = fetch_config(client, keys, 10.0)
        assert got.tables == TABLES and got.sha256 == config_hash(TABLES)
        with pytest.raises(ConfigError, match="no world of run 'other' answered"):
            fetch_config(client, Keys("other"), 0.0)  # another run's world: nobody answers
    finally:
        client.close()
        queryable.undeclare()
        router.close()
