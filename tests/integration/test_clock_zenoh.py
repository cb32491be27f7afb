"""Clock offset estimation over real Zenoh: a robot process's pinger against the edge's clock queryable on
one host estimates zero."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from edge_server.server import EdgeConfig, EdgeServer
from robot_agent.agent_cli import ClockPinger
from shared.keys import Keys
from shared.maps.scenario import Scenario, load_scenario
from shared.transport import ConnectionConfig, ZenohTransport, open_transport
from tests.support.fleet import free_port
from tests.support.paths import DATA

pytestmark = pytest.mark.timeout(60)

MS = 1_000_000


@pytest.fixture(scope="module")
def crossing() -> Scenario:
    return load_scenario(DATA / "crossing.toml")


# --- real Zenoh on one host ---------------------------------------------------------------------------


@pytest.fixture
def zenoh_net() -> Iterator[tuple[ZenohTransport, ZenohTransport]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    opened: list[ZenohTransport] = []
    try:
        opened.append(open_transport(ConnectionConfig(mode="router", listen=(endpoint,))))
        opened.append(open_transport(ConnectionConfig(mode="client", connect=(endpoint,))))
        opened.append(open_transport(ConnectionConfig(mode="client", connect=(endpoint,))))
        yield opened[1], opened[2]
    finally:
        for t in reversed(opened):
            t.close()


# --- the edge and the robot use the offset (in-memory bus) ----------------------------------------------


def test_robot_pinger_against_the_edge_on_one_host_estimates_zero(
    zenoh_net: tuple[ZenohTransport, ZenohTransport], crossing: Scenario
) -> None:
    edge_transport, robot_transport = zenoh_net
    edge = EdgeServer(edge_transport, crossing, EdgeConfig())
    edge.activate()  # its clock queryable is served from here
    got: list[tuple[int, int]] = []
    pinger = ClockPinger(robot_transport, Keys("demo").clock(), lambda o, r: got.append((o, r)), period_s=0.1)
    try:
        deadline = time.monotonic() + 10
        while len(pinger.sync) < 8 and time.monotonic() < deadline:
            pinger.ping()
        est = pinger.sync.estimate()
        assert est is not None and len(pinger.sync) >= 8, "no clock replies from the edge"
        assert abs(est.offset_ns) < 1 * MS, est
        assert 0 <= est.rtt_ns < 20 * MS
        pinger.start()  # the background thread hands estimates on
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.02)
        assert got and abs(got[-1][0]) < 1 * MS
    finally:
        pinger.stop()
        edge.stop()
    assert not pinger.running
