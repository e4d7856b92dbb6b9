"""Fixtures shared by the unit tests of the nodes."""

import pytest

from operations.processes import free_port
from swarm_protocol import node as znode


@pytest.fixture
def router_session():
    """A zenoh router session of our own on a free loopback port (multicast scouting off)."""
    session = znode.open_session(
        znode.SessionOptions("router", listen=(f"tcp/127.0.0.1:{free_port()}",))
    )
    yield session
    session.close()
