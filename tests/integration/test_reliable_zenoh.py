"""No lost sightings over real Zenoh: reliable publishers keep their recent samples, late subscribers get
them as history and again after a cut; and `bench history` runs its trials."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from shared.linkemu import LinkEmulator
from shared.transport import ConnectionConfig, Inbox, Received, ZenohTransport, open_transport
from tests.support.fleet import free_port

pytestmark = pytest.mark.timeout(90)

KEY = "edgefleet/t/robot/r1/sightings"
ALL = "edgefleet/t/robot/*/sightings"


# --- in memory ----------------------------------------------------------------------------------------


# --- real Zenoh sessions --------------------------------------------------------------------------------


class _Net:
    """A router and client sessions on loopback; every session (and the link emulator) closed at the end."""

    def __init__(self) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.opened: list[ZenohTransport] = []
        self.emus: list[LinkEmulator] = []
        self.open(ConnectionConfig(mode="router", listen=(self.endpoint,)))

    def open(self, conn: ConnectionConfig) -> ZenohTransport:
        t = open_transport(conn)
        self.opened.append(t)
        return t

    def client(self, endpoint: str | None = None) -> ZenohTransport:
        return self.open(ConnectionConfig(connect=(endpoint or self.endpoint,), lease_s=1.0))

    def link(self) -> tuple[LinkEmulator, str]:
        emu = LinkEmulator(upstream=("127.0.0.1", self.port))
        self.emus.append(emu)
        return emu, f"tcp/127.0.0.1:{emu.start()}"

    def close(self) -> None:
        for t in reversed(self.opened):
            t.close()
        for emu in self.emus:
            emu.stop()


@pytest.fixture
def net() -> Iterator[_Net]:
    n = _Net()
    try:
        yield n
    finally:
        n.close()


def _collect(inbox: Inbox[Received], into: list[int]) -> Callable[[], int]:
    def count() -> int:
        into.extend(int(r.payload) for r in inbox.drain())
        return len(into)

    return count


def wait_for_count(count: Callable[[], int], n: int, *, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if count() >= n:
            return True
        time.sleep(0.02)
    return count() >= n


# --- end to end -----------------------------------------------------------------------------------------


def test_zenoh_subscriber_opened_later_gets_every_sample_put_before(net: _Net) -> None:
    robot = net.client()
    pub = robot.reliable_publisher(KEY, history=64)
    n = 40
    for i in range(n):
        pub.put(str(i).encode())
    time.sleep(0.2)
    edge = net.client()  # its session did not exist when the samples were put
    inbox: Inbox[Received] = Inbox()
    edge.subscribe_reliable(ALL, inbox)
    got: list[int] = []
    assert wait_for_count(_collect(inbox, got), n)
    time.sleep(0.3)
    _collect(inbox, got)()
    assert got == list(range(n))


def test_zenoh_a_late_publisher_is_asked_for_its_history(net: _Net) -> None:
    edge = net.client()
    inbox: Inbox[Received] = Inbox()
    edge.subscribe_reliable(ALL, inbox)
    robot = net.client()
    pub = robot.reliable_publisher(KEY, history=64)
    for i in range(10):  # may go out before the router knows the subscriber: the history repairs it
        pub.put(str(i).encode())
    got: list[int] = []
    assert wait_for_count(_collect(inbox, got), 10)
    time.sleep(0.3)
    _collect(inbox, got)()
    assert got == list(range(10))


def test_zenoh_fetch_history_asks_one_publishers_cache_for_its_newest_samples(net: _Net) -> None:
    robot, other, edge = net.client(), net.client(), net.client()
    pub = robot.reliable_publisher(KEY, history=64)
    other_pub = other.reliable_publisher(KEY.replace("r1", "r2"), history=64)
    for i in range(30):
        pub.put(str(i).encode())
        other_pub.put(b"-1")
    time.sleep(0.2)
    inbox: Inbox[Received] = Inbox()
    edge.fetch_history(KEY, inbox, newest=5)  # returns at once: the replies come into the inbox
    got: list[int] = []
    assert wait_for_count(_collect(inbox, got), 5)
    time.sleep(0.3)
    replies = inbox.drain()
    assert got + [int(r.payload) for r in replies] == list(range(25, 30))
    with pytest.raises(ValueError):
        edge.fetch_history(KEY, inbox, newest=0)
    edge.fetch_history("edgefleet/t/robot/nobody/sightings", inbox, newest=5)
    time.sleep(0.3)
    assert len(inbox) == 0


def test_zenoh_samples_put_during_a_link_cut_arrive_exactly_once(net: _Net) -> None:
    emu, robot_endpoint = net.link()
    robot = net.client(robot_endpoint)  # the robot reaches the router through the emulated link
    edge = net.client()
    inbox: Inbox[Received] = Inbox()
    edge.subscribe_reliable(ALL, inbox)
    pub = robot.reliable_publisher(KEY, history=256)
    got: list[int] = []
    count = _collect(inbox, got)
    pub.put(b"0")
    assert wait_for_count(count, 1)
    i = 1
    t0 = time.monotonic()
    cut_at = None
    while time.monotonic() - t0 < 4.0:  # 20 Hz for 4 s, the link down for 2 s of it
        if cut_at is None and time.monotonic() - t0 > 1.0:
            emu.cut(2.0)
            cut_at = i
        pub.put(str(i).encode())
        i += 1
        time.sleep(0.05)
    assert cut_at is not None
    assert wait_for_count(count, i, timeout_s=10.0)
    time.sleep(1.0)  # a heartbeat period and more: nothing arrives twice
    count()
    assert got == list(range(i))
    assert emu.stats()["connections"] >= 2  # the robot's session was reset and reconnected


def test_bench_history_runs_trials_and_checks_the_repair(tmp_path: Path) -> None:
    """`edgefleet bench history`, short, without history so that every trial misses what was put before
    it: fetch_history (the edge's repair) brings all of it back over real Zenoh."""
    from benchmarks import history
    from edgefleet.cli import build_parser

    out = tmp_path / "history.json"
    argv = ["bench", "history", "--trials", "3", "--collect-s", "0.5", "--repair-s", "0.5", "--quiet"]
    assert history.run(build_parser().parse_args([*argv, "--no-history", "--json", str(out)])) == 0
    result = json.loads(out.read_text())
    assert len(result["trials"]) == 3 and result["trials_missing_samples"] == 3
    assert result["samples_missed"] >= 3 * 20  # 0.5 s at 50 Hz before each, at least
    assert result["trials_still_missing_after_repair"] == 0
    assert all(t["delivered"] >= 10 for t in result["trials"])  # 0.5 s at 50 Hz, at least the live ones
