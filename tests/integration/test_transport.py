"""The transport seam over real Zenoh sessions on 127.0.0.1 (multicast off, no mocks), and the in-memory
bus held to the same behaviour."""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from shared.membus import MemoryBus
from shared.transport import (
    DEFAULT_ROUTER_ENDPOINT,
    ConnectionConfig,
    Inbox,
    PresenceEvent,
    Received,
    Transport,
    ZenohTransport,
    add_connection_flags,
    connection_from_args,
    key_matches,
    open_transport,
)
from tests.support.fleet import free_port

pytestmark = pytest.mark.timeout(60)

WAIT_S = 5.0


def wait_for(predicate: Callable[[], bool], *, timeout_s: float = WAIT_S, poll_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def put_until_received(
    sender: Transport, key: str, payload: bytes, inbox: Inbox[Received], *, timeout_s: float = WAIT_S
) -> list[Received]:
    """Put `payload` until it arrives: a subscription takes a moment to reach the router."""
    deadline = time.monotonic() + timeout_s
    got: list[Received] = []
    while time.monotonic() < deadline:
        sender.put(key, payload)
        item = inbox.get(0.05)
        if item is not None:
            got.append(item)
            got.extend(inbox.drain())
            return got
    return got


def query_until_answered(asker: Transport, selector: str, payload: bytes) -> list[Received]:
    """Query until a reply comes: a queryable takes a moment to reach the router."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        replies = asker.query(selector, payload, timeout_s=0.5)
        if replies:
            return replies
        time.sleep(0.02)
    pytest.fail(f"no reply to {selector}")


def presence_until(inbox: Inbox[PresenceEvent], key: str, alive: bool) -> bool:
    seen: list[PresenceEvent] = []

    def check() -> bool:
        seen.extend(inbox.drain())
        return any(e.key == key and e.alive == alive for e in seen)

    return wait_for(check)


class Net:
    """Zenoh sessions opened for one test; every one is closed at teardown."""

    def __init__(self) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.opened: list[ZenohTransport] = []
        self.router = self.open(ConnectionConfig(mode="router", listen=(self.endpoint,)))

    def open(self, conn: ConnectionConfig) -> ZenohTransport:
        t = open_transport(conn)
        self.opened.append(t)
        return t

    def client(self) -> ZenohTransport:
        return self.open(ConnectionConfig(mode="client", connect=(self.endpoint,)))

    def close(self) -> None:
        for t in reversed(self.opened):
            t.close()


@pytest.fixture
def net() -> Iterator[Net]:
    n = Net()
    try:
        yield n
    finally:
        n.close()


@pytest.fixture(params=["zenoh", "memory"])
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[Transport, Transport]]:
    """Two participants: two Zenoh clients through a router, or two transports on one MemoryBus."""
    if request.param == "memory":
        bus = MemoryBus()
        a, b = bus.transport(), bus.transport()
        try:
            yield a, b
        finally:
            a.close()
            b.close()
        return
    n = Net()
    try:
        yield n.client(), n.client()
    finally:
        n.close()


# --- pub/sub, liveliness, queries through a router ----------------------------------------------------


def test_pub_sub_between_two_clients_through_a_router(net: Net) -> None:
    a, b = net.client(), net.client()
    inbox: Inbox[Received] = Inbox()
    b.subscribe("edgefleet/t/robot/*/pose", inbox)
    got = put_until_received(a, "edgefleet/t/robot/r1/pose", b"\x01\x02", inbox)
    assert got, "no sample came through the router"
    assert got[0].key == "edgefleet/t/robot/r1/pose"
    assert got[0].payload == b"\x01\x02"
    assert got[0].received_ns > 0

    # A declared publisher delivers too, and a key outside the expression is not delivered.
    pub = a.publisher("edgefleet/t/robot/r2/pose", droppable=True)
    for i in range(5):
        pub.put(bytes([i]))
    a.put("edgefleet/t/robot/r2/route", b"not for this subscriber")
    assert wait_for(lambda: len(inbox) >= 5)
    time.sleep(0.1)
    items = inbox.drain()
    assert [x.payload for x in items if x.key.endswith("r2/pose")] == [bytes([i]) for i in range(5)]
    assert all(x.key.endswith("/pose") for x in items)


def test_router_stamps_split_a_sample_s_journey_at_the_router(net: Net) -> None:
    a, b = net.client(), net.client()
    stamped: Inbox[Received] = Inbox()
    plain: Inbox[Received] = Inbox()
    b.subscribe("edgefleet/t/robot/*/pose", stamped, router_stamps=True)
    b.subscribe("edgefleet/t/robot/*/pose", plain)
    before_ns = time.time_ns()
    got = put_until_received(a, "edgefleet/t/robot/r1/pose", b"\x01", stamped)
    assert got, "no sample came through the router"
    assert wait_for(lambda: len(plain) > 0)
    # the router stamped it on this host's clock, between the first put and its receipt here
    for item in got:
        assert item.routed_ns is not None
        assert before_ns - 1_000_000 <= item.routed_ns <= item.received_ns + 1_000_000
    assert all(item.routed_ns is None for item in plain.drain()), "asked for no stamps, given none"


def test_liveliness_token_appears_and_disappears(net: Net) -> None:
    watcher, owner = net.client(), net.client()
    events: Inbox[PresenceEvent] = Inbox()
    watcher.watch_presence("edgefleet/t/alive/robot/*", events)
    time.sleep(0.2)  # the watch must reach the router before the token
    token = owner.declare_token("edgefleet/t/alive/robot/r1")
    assert presence_until(events, "edgefleet/t/alive/robot/r1", True)
    token.close()
    assert presence_until(events, "edgefleet/t/alive/robot/r1", False)


def test_token_disappears_when_its_session_closes(net: Net) -> None:
    watcher, owner = net.client(), net.client()
    events: Inbox[PresenceEvent] = Inbox()
    watcher.watch_presence("edgefleet/t/alive/**", events)
    owner.declare_token("edgefleet/t/alive/robot/r7")
    assert presence_until(events, "edgefleet/t/alive/robot/r7", True)
    t0 = time.monotonic()
    owner.close()
    assert presence_until(events, "edgefleet/t/alive/robot/r7", False)
    assert time.monotonic() - t0 < 2.0, "a closed session must be noticed quickly, not after its lease"


def test_watch_with_history_sees_tokens_declared_before(net: Net) -> None:
    owner = net.client()
    owner.declare_token("edgefleet/t/alive/robot/early1")
    owner.declare_token("edgefleet/t/alive/robot/early2")
    owner.declare_token("edgefleet/t/alive/edge/e1")
    time.sleep(0.3)  # let the tokens reach the router
    watcher = net.client()
    events: Inbox[PresenceEvent] = Inbox()
    watcher.watch_presence("edgefleet/t/alive/robot/*", events)
    seen: set[str] = set()

    def both() -> bool:
        seen.update(e.key for e in events.drain() if e.alive)
        return {"edgefleet/t/alive/robot/early1", "edgefleet/t/alive/robot/early2"} <= seen

    assert wait_for(both), seen
    assert "edgefleet/t/alive/edge/e1" not in seen


def test_queryable_replies(net: Net) -> None:
    server, asker = net.client(), net.client()
    calls: list[tuple[str, bytes]] = []

    def handler(key: str, payload: bytes) -> bytes:
        calls.append((key, payload))
        return b"metrics:" + payload

    server.serve("edgefleet/t/edge/metrics", handler)
    replies = query_until_answered(asker, "edgefleet/t/edge/metrics", b"q")
    assert replies[0].key == "edgefleet/t/edge/metrics"
    assert replies[0].payload == b"metrics:q"
    assert calls[-1] == ("edgefleet/t/edge/metrics", b"q")


def test_queryable_handler_that_fails_or_declines_gives_no_reply(net: Net) -> None:
    server, asker = net.client(), net.client()

    def failing(key: str, payload: bytes) -> bytes | None:
        if payload == b"boom":
            raise RuntimeError("handler bug")
        return None if payload == b"none" else b"ok"

    server.serve("edgefleet/t/edge/q", failing)
    assert wait_for(lambda: bool(asker.query("edgefleet/t/edge/q", b"x", timeout_s=0.5)))
    assert asker.query("edgefleet/t/edge/q", b"boom", timeout_s=0.5) == []
    assert asker.query("edgefleet/t/edge/q", b"none", timeout_s=0.5) == []


def test_query_without_a_replier_returns_empty_within_the_timeout(net: Net) -> None:
    asker = net.client()
    t0 = time.monotonic()
    assert asker.query("edgefleet/t/edge/nobody", timeout_s=0.3) == []
    assert time.monotonic() - t0 < 0.3 + 1.0


# --- Inbox ---------------------------------------------------------------------------------------------


def test_inbox_overflow_drops_oldest_and_counts() -> None:
    inbox: Inbox[int] = Inbox(maxlen=3)
    for i in range(5):
        inbox.push(i)
    assert inbox.dropped == 2
    assert len(inbox) == 3
    assert inbox.drain(max_items=2) == [2, 3]
    assert inbox.drain() == [4]
    assert inbox.drain() == []
    t0 = time.monotonic()
    assert inbox.get(0.05) is None
    assert time.monotonic() - t0 >= 0.04


# --- configuration ---------------------------------------------------------------------------------------


def _json(conf: Any, key: str) -> Any:
    return json.loads(conf.get_json(key))


def test_connection_config_from_a_json5_file(tmp_path: Path) -> None:
    path = tmp_path / "client.json5"
    path.write_text(
        """// a client that connects to two routers
        {
          mode: "client",
          connect: { endpoints: ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"] },
          transport: { link: { tx: { lease: 4000 } } }, // trailing commas and comments are JSON5
        }
        """
    )
    conf = ConnectionConfig(config_file=path).to_zenoh()
    assert _json(conf, "mode") == "client"
    assert _json(conf, "connect/endpoints") == ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"]
    assert _json(conf, "transport/link/tx/lease") == 4000
    assert _json(conf, "scouting/multicast/enabled") is False

    # Fields set on the ConnectionConfig override the file.
    conf = ConnectionConfig(
        mode="peer",
        config_file=path,
        connect=("tcp/127.0.0.1:7003",),
        listen=("tcp/127.0.0.1:7004",),
        lease_s=1.5,
    ).to_zenoh()
    assert _json(conf, "mode") == "peer"
    assert _json(conf, "connect/endpoints") == ["tcp/127.0.0.1:7003"]
    assert _json(conf, "listen/endpoints") == ["tcp/127.0.0.1:7004"]
    assert _json(conf, "transport/link/tx/lease") == 1500


@pytest.mark.parametrize(
    "text", ['{ mode: "client", connect: { endpoints: [ }', '{ mode: "sideways" }', "{ no_such_section: 1 }"]
)
def test_broken_config_file_is_a_value_error_naming_the_file(tmp_path: Path, text: str) -> None:
    path = tmp_path / "broken.json5"
    path.write_text(text)
    with pytest.raises(ValueError, match=r"broken\.json5"):
        ConnectionConfig(config_file=path).to_zenoh()


def test_missing_config_file_is_a_value_error_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"absent\.json5"):
        ConnectionConfig(config_file=tmp_path / "absent.json5").to_zenoh()


def test_bad_override_is_a_value_error_naming_the_key() -> None:
    with pytest.raises(ValueError, match="connect/endpoints"):
        ConnectionConfig(connect=("not an endpoint",)).to_zenoh()


def _parse(argv: list[str], **kw: Any) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_connection_flags(parser, **kw)
    return parser.parse_args(argv)


def test_connection_from_args_defaults() -> None:
    conn = connection_from_args(_parse([]))
    assert conn == ConnectionConfig(mode="client", connect=(DEFAULT_ROUTER_ENDPOINT,))
    assert conn.multicast_scouting is False

    # A peer or a router does not go looking for the default router; a config file says where to go.
    assert connection_from_args(_parse(["--mode", "peer"])).connect == ()
    assert connection_from_args(_parse([], default_mode="router")).mode == "router"
    assert connection_from_args(_parse([], default_mode="router")).connect == ()
    assert connection_from_args(_parse(["--config", "c.json5"])) == ConnectionConfig(
        config_file=Path("c.json5")
    )

    conn = connection_from_args(
        _parse(
            ["--connect", "tcp/10.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447", "--listen", "tcp/0.0.0.0:0"]
        ),
        lease_s=2.0,
    )
    assert conn.connect == ("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447")
    assert conn.listen == ("tcp/0.0.0.0:0",)
    assert conn.lease_s == 2.0
    with pytest.raises(SystemExit):
        _parse(["--mode", "sideways"])


@pytest.mark.parametrize(
    ("key_expr", "key", "matches"),
    [
        ("a/b/c", "a/b/c", True),
        ("a/b/c", "a/b/d", False),
        ("a/b", "a/b/c", False),
        ("a/b/c", "a/b", False),
        ("a/*/c", "a/b/c", True),
        ("a/*/c", "a/b/x/c", False),
        ("a/*", "a", False),
        ("a/**", "a", True),
        ("a/**", "a/b/c/d", True),
        ("a/**/d", "a/d", True),
        ("a/**/d", "a/b/c/d", True),
        ("a/**/d", "a/b/c/e", False),
        ("**", "anything/at/all", True),
        ("edgefleet/f1/robot/*/pose", "edgefleet/f1/robot/r1/pose", True),
        ("edgefleet/f1/robot/*/pose", "edgefleet/f2/robot/r1/pose", False),
        ("edgefleet/f1/alive/**", "edgefleet/f1/alive/robot/r1", True),
    ],
)
def test_key_matches(key_expr: str, key: str, matches: bool) -> None:
    assert key_matches(key_expr, key) is matches


# --- the in-memory bus behaves like Zenoh --------------------------------------------------------------


def test_the_same_scenario_on_zenoh_and_on_the_memory_bus(pair: tuple[Transport, Transport]) -> None:
    robot, edge = pair
    poses: Inbox[Received] = Inbox()
    presence: Inbox[PresenceEvent] = Inbox()
    edge.subscribe("edgefleet/f/robot/*/pose", poses)
    edge.watch_presence("edgefleet/f/alive/robot/*", presence)
    edge.serve("edgefleet/f/edge/metrics", lambda key, payload: b"n=" + payload)

    token = robot.declare_token("edgefleet/f/alive/robot/r1")
    assert presence_until(presence, "edgefleet/f/alive/robot/r1", True)

    got = put_until_received(robot, "edgefleet/f/robot/r1/pose", b"pose", poses)
    assert [(r.key, r.payload) for r in got][:1] == [("edgefleet/f/robot/r1/pose", b"pose")]
    robot.put("edgefleet/f/robot/r1/status", b"not a pose")  # outside the subscription
    pub = robot.publisher("edgefleet/f/robot/r1/pose", droppable=True)
    pub.put(b"p2")
    assert wait_for(lambda: len(poses) >= 1)
    assert [r.payload for r in poses.drain()][-1] == b"p2"

    replies = query_until_answered(robot, "edgefleet/f/edge/metrics", b"7")
    assert [(r.key, r.payload) for r in replies] == [("edgefleet/f/edge/metrics", b"n=7")]
    assert robot.query("edgefleet/f/edge/none", timeout_s=0.2) == []

    token.close()
    assert presence_until(presence, "edgefleet/f/alive/robot/r1", False)

    # After the robot closes, its later tokens are gone too, and closing twice is harmless.
    robot.declare_token("edgefleet/f/alive/robot/r2")
    assert presence_until(presence, "edgefleet/f/alive/robot/r2", True)
    robot.close()
    robot.close()
    assert presence_until(presence, "edgefleet/f/alive/robot/r2", False)
