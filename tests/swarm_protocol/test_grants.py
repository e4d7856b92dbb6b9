"""Grants: which robots an agent may host."""

import json

import pytest

from swarm_protocol.errors import ConfigError
from swarm_protocol.grants import Grants
from swarm_protocol.keys import agent_plan


def test_an_agent_is_covered_for_its_own_robots_only():
    grants = Grants(agent_plan(3, 2), 2)
    assert grants.covers("agent-2", (2, 3)) and grants.covers("agent-2", (3,))
    assert not grants.covers("agent-2", (0,))
    assert not grants.covers("agent-2", (3, 4))
    assert not grants.covers("agent-1", (1,))  # no such agent: agent-0 hosts robots 0 and 1


def test_grants_round_trip_through_their_file(tmp_path):
    path = tmp_path / "agents.json"
    path.write_text(Grants(agent_plan(2, 3), 3).to_json())
    loaded = Grants.load(path)
    assert dict(loaded.agents) == {"agent-0": (0, 1, 2), "agent-3": (3, 4, 5)}
    assert loaded.robots_per_agent == 3


@pytest.mark.parametrize(
    ("content", "says"),
    [
        ("not json", "not a grants file"),
        (json.dumps({"agents": {}}), "not a grants file"),
        (json.dumps({"robots_per_agent": 1, "agents": {"a/b": [0]}}), "agent id"),
        (json.dumps({"robots_per_agent": 1, "agents": {"a": [-1]}}), "robot id"),
        (json.dumps({"robots_per_agent": 0, "agents": {}}), "robots_per_agent"),
        (json.dumps({"robots_per_agent": 1, "agents": {"a": [0], "b": [0]}}), "granted to a and b"),
    ],
)
def test_a_bad_grants_file_is_an_error_naming_it(tmp_path, content, says):
    path = tmp_path / "agents.json"
    path.write_text(content)
    with pytest.raises(ConfigError, match=says) as err:
        Grants.load(path)
    assert str(path) in str(err.value)


def test_a_missing_grants_file_says_so(tmp_path):
    with pytest.raises(ConfigError, match="no such grants file"):
        Grants.load(tmp_path / "agents.json")
