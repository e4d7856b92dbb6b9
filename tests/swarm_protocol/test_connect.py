"""A client whose router is not there yet keeps trying until its --connect-timeout."""

import logging
import threading
import time

import pytest

from operations.processes import free_port
from swarm_protocol import node as znode


def _client(endpoint: str, timeout_s: float) -> znode.SessionOptions:
    return znode.SessionOptions("client", connect=(endpoint,), connect_timeout_s=timeout_s)


def test_a_client_started_before_its_router_waits_for_it_and_says_where_it_tries(caplog):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    routers = []

    def start_router_later() -> None:
        time.sleep(1.5)
        routers.append(znode.open_session(znode.SessionOptions("router", listen=(endpoint,))))

    later = threading.Thread(target=start_router_later)
    later.start()
    try:
        with caplog.at_level(logging.WARNING, logger="swarm_protocol.node"):
            session = znode.open_session(_client(endpoint, 30.0))
        session.close()
    finally:
        later.join()
        for r in routers:
            r.close()
    tries = [r.getMessage() for r in caplog.records if "trying again" in r.getMessage()]
    assert tries and all(endpoint in m for m in tries)


def test_a_client_gives_up_after_its_timeout_naming_the_address():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match="gave up after") as err:
        znode.open_session(_client(endpoint, 1.5))
    assert time.monotonic() - t0 >= 1.5
    assert endpoint in str(err.value) and "world server running" in str(err.value)
    # control: a timeout of 0 is one try, at once
    t0 = time.monotonic()
    with pytest.raises(ConnectionError) as once:
        znode.open_session(_client(endpoint, 0.0))
    assert time.monotonic() - t0 < 1.5 and "gave up" not in str(once.value)
