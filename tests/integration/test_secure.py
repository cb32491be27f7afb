"""The secured Zenoh network of docs/deployment.md, with real sessions against a Python router on a free
loopback port: mutual TLS with `edgefleet certs` credentials and the access rules of edgefleet/certs.py
(default deny), and the user/password variant.

Denied puts fail silently for the sender (docs/design.md), so every "sees nothing" check waits, then sends an
allowed sample the same way and checks that it does arrive: the silence is the rule, not a slow link.
"""

from __future__ import annotations

import json
import stat
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from edgefleet.certs import CLIENT_CN, EDGE_CN, ROUTER_CN, Pki, create_pki
from shared.codec import encode
from shared.keys import Keys
from shared.messages import FleetView, Pose, Sightings
from shared.transport import (
    ConnectionConfig,
    Inbox,
    PresenceEvent,
    Received,
    ZenohTransport,
    open_transport,
    security_json5,
)
from tests.support.fleet import free_port

pytestmark = pytest.mark.timeout(90)

KEYS = Keys("demo")
ROBOTS = ("r1", "r2")
QUIET_S = 1.0  # how long a denied sample is waited for
ARRIVE_S = 5.0  # how long an allowed one may take


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    return create_pki(tmp_path_factory.mktemp("pki"), ROBOTS, fleet="demo")


@pytest.fixture(scope="module")
def rogue(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    """The same names, signed by another CA."""
    return create_pki(tmp_path_factory.mktemp("rogue"), ROBOTS, fleet="demo")


@dataclass
class Net:
    """A secured router and the sessions a test opened on it (all closed after the test)."""

    endpoint: str
    pki: Pki
    config_dir: Path
    auth: str
    opened: list[ZenohTransport]

    def join(self, identity: str | None, **overrides: object) -> ZenohTransport:
        """A client session as `identity` (None: no identity at all)."""
        if self.auth == "mtls":
            tls_dir = overrides.pop("tls_dir", self.pki.out)
            if identity is None:  # trusts the router, presents nothing
                extra: tuple[tuple[str, str], ...] = (
                    ("transport/link/tls/root_ca_certificate", json.dumps(str(self.pki.ca))),
                    ("transport/link/tls/enable_mtls", "false"),
                )
            else:
                extra = security_json5(mode="client", identity=identity, tls_dir=tls_dir, password_file=None)  # type: ignore[arg-type]
            config = self.config_dir / "client-mtls.json5"
        else:
            given = overrides.pop("password_file", None)
            password_file = given if isinstance(given, Path) else self.pki.password_file(str(identity))
            extra = security_json5(
                mode="client", identity=identity, tls_dir=None, password_file=password_file
            )
            config = self.config_dir / "client-usrpwd.json5"
        extra += tuple(overrides.pop("extra", ()))  # type: ignore[arg-type]
        conn = ConnectionConfig(
            mode="client", connect=(self.endpoint,), config_file=config, extra_json5=extra
        )
        t = open_transport(conn)
        self.opened.append(t)
        return t


def _router(pki: Pki, auth: str, tmp_path: Path) -> Iterator[Net]:
    scheme = "tls" if auth == "mtls" else "tcp"
    endpoint = f"{scheme}/127.0.0.1:{free_port()}"
    if auth == "mtls":
        extra = security_json5(mode="router", identity=ROUTER_CN, tls_dir=pki.out, password_file=None)
    else:
        extra = security_json5(mode="router", identity=None, tls_dir=None, password_file=pki.dictionary)
    conn = ConnectionConfig(
        mode="router",
        listen=(endpoint,),
        config_file=pki.out / "zenoh" / f"router-{auth}.json5",
        extra_json5=extra,
    )
    router = open_transport(conn)
    net = Net(endpoint, pki, Path(__file__).resolve().parents[2] / "deploy" / "zenoh", auth, [])
    try:
        yield net
    finally:
        for t in reversed(net.opened):
            t.close()
        router.close()


@pytest.fixture
def mtls(pki: Pki, tmp_path: Path) -> Iterator[Net]:
    yield from _router(pki, "mtls", tmp_path)


@pytest.fixture
def usrpwd(pki: Pki, tmp_path: Path) -> Iterator[Net]:
    yield from _router(pki, "usrpwd", tmp_path)


def wait_for(inbox: Inbox[Received], pred: Callable[[Received], bool], timeout_s: float) -> list[Received]:
    """Everything `inbox` received until one sample satisfies `pred` or `timeout_s` passes."""
    got: list[Received] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        item = inbox.get(timeout_s=0.05)
        if item is not None:
            got.append(item)
            if pred(item):
                break
    return got


def subscribed(t: ZenohTransport, key_expr: str) -> Inbox[Received]:
    inbox: Inbox[Received] = Inbox()
    t.subscribe(key_expr, inbox)
    return inbox


def robot_keys(t: ZenohTransport) -> Inbox[Received]:
    """The edge's subscriptions to every robot's uplink topics, into one inbox (the edge may not
    subscribe to ``robot/**``: a rule on ``robot/*/pose`` does not cover it)."""
    inbox: Inbox[Received] = Inbox()
    for topic in ("pose", "sightings", "status", "scan"):
        t.subscribe(KEYS.all_robots(topic), inbox)  # type: ignore[arg-type]
    return inbox


def pose(rid: str, seq: int = 1) -> bytes:
    return encode(Pose(rid, seq, time.time_ns(), 1.0, 2.0, 0.0))


def settle() -> None:
    time.sleep(0.3)  # declarations reach the router


# --- credentials -------------------------------------------------------------------------------------------


def test_certs_are_issued_per_identity_with_private_keys(pki: Pki) -> None:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    for name in (*ROBOTS, EDGE_CN, CLIENT_CN, ROUTER_CN):
        assert stat.S_IMODE(pki.key(name).stat().st_mode) == 0o600
        cert = x509.load_pem_x509_certificate(pki.cert(name).read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
    router = x509.load_pem_x509_certificate(pki.cert(ROUTER_CN).read_bytes())
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {"router", "localhost"} <= set(sans.get_values_for_type(x509.DNSName))
    assert stat.S_IMODE(pki.dictionary.stat().st_mode) == 0o600
    assert stat.S_IMODE((pki.out / "ca.key").stat().st_mode) == 0o600


def test_an_existing_ca_is_kept_unless_forced(tmp_path: Path) -> None:
    first = create_pki(tmp_path, ["r1"])
    ca = first.ca.read_bytes()
    second = create_pki(tmp_path, ["r1", "r2"])
    assert second.ca.read_bytes() == ca  # r2 is signed by the same CA
    assert create_pki(tmp_path, ["r1"], force=True).ca.read_bytes() != ca


def test_the_certs_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from edgefleet.cli import main

    assert main(["certs", "--out", str(tmp_path / "c"), "--robots", "r7,r8", "--fleet", "f2"]) == 0
    for name in ("ca", "r7", "r8", EDGE_CN, CLIENT_CN, ROUTER_CN):
        assert (tmp_path / "c" / f"{name}.pem").is_file()
    acl = (tmp_path / "c" / "zenoh" / "router-mtls.json5").read_text()
    assert "edgefleet/f2/robot/r7/pose" in acl and "r1" not in acl
    assert main(["certs", "--out", str(tmp_path / "d"), "--robots", "bad/id"]) == 1


# --- mutual TLS: who may connect ---------------------------------------------------------------------------


def test_edge_and_robots_with_their_certificates_work_end_to_end(mtls: Net) -> None:
    edge, r1 = mtls.join(EDGE_CN), mtls.join("r1")
    poses = subscribed(edge, KEYS.all_robots("pose"))  # type: ignore[arg-type]
    presence: Inbox[PresenceEvent] = Inbox()
    edge.watch_presence(KEYS.alive_robots(), presence)
    edge.serve(KEYS.clock(), lambda key, payload: b"tick")
    route, world, fleet = (subscribed(r1, k) for k in (KEYS.route("r1"), KEYS.map(), KEYS.fleet_view()))
    r1.declare_token(KEYS.alive_robot("r1"))
    settle()
    pub = r1.publisher(KEYS.pose("r1"), droppable=True)  # as the agent publishes
    payload = pose("r1")
    pub.put(payload)
    got = wait_for(poses, lambda s: True, ARRIVE_S)
    assert [(s.key, s.payload) for s in got] == [(KEYS.pose("r1"), payload)]
    edge.put(KEYS.route("r1"), b"route")
    edge.put(KEYS.map(), b"map")
    edge.put(KEYS.fleet_view(), encode(FleetView(1, [("r1", 0.0, 0.0, 0.0, 0.25)])))
    assert [s.payload for s in wait_for(route, lambda s: True, ARRIVE_S)] == [b"route"]
    assert [s.payload for s in wait_for(world, lambda s: True, ARRIVE_S)] == [b"map"]
    assert len(wait_for(fleet, lambda s: True, ARRIVE_S)) == 1
    assert [r.payload for r in r1.query(KEYS.clock(), timeout_s=2.0)] == [b"tick"]
    event = presence.get(timeout_s=ARRIVE_S)
    assert event is not None and (event.key, event.alive) == (KEYS.alive_robot("r1"), True)


def test_a_client_without_a_certificate_cannot_connect(mtls: Net) -> None:
    with pytest.raises(Exception, match="Unable to connect"):
        mtls.join(None)
    plain = ConnectionConfig(mode="client", connect=(mtls.endpoint.replace("tls/", "tcp/"),))
    with pytest.raises(Exception, match="Unable to connect"):
        open_transport(plain)  # plain tcp to the tls port


def test_a_client_with_a_certificate_from_another_ca_cannot_connect(mtls: Net, rogue: Pki) -> None:
    # it trusts the right CA (so the router is verified) but presents a rogue certificate for "r1"
    tls = "transport/link/tls"
    extra = (
        (f"{tls}/connect_certificate", json.dumps(str(rogue.cert("r1")))),
        (f"{tls}/connect_private_key", json.dumps(str(rogue.key("r1")))),
    )
    with pytest.raises(Exception, match="Unable to connect"):
        mtls.join("r1", extra=extra)
    # and with the rogue CA as its root too, it does not even accept the router
    with pytest.raises(Exception, match="Unable to connect"):
        mtls.join("r1", tls_dir=rogue.out)


# --- mutual TLS: what each identity may do -----------------------------------------------------------------


def test_a_robot_cannot_publish_on_another_robots_keys(mtls: Net) -> None:
    edge, r1 = mtls.join(EDGE_CN), mtls.join("r1")
    seen = robot_keys(edge)
    presence: Inbox[PresenceEvent] = Inbox()
    edge.watch_presence(KEYS.alive_robots(), presence)
    settle()
    for topic in ("pose", "sightings", "status", "scan"):
        r1.put(KEYS.robot("r2", topic), b"spoofed")  # type: ignore[arg-type]
    r1.publisher(KEYS.pose("r2"), droppable=True).put(b"spoofed")
    r1.declare_token(KEYS.alive_robot("r2"))
    got = wait_for(seen, lambda s: False, QUIET_S)
    assert got == []
    assert presence.get(timeout_s=0.2) is None
    r1.put(KEYS.pose("r1"), b"own")  # the path itself works
    got = wait_for(seen, lambda s: True, ARRIVE_S)
    assert [(s.key, s.payload) for s in got] == [(KEYS.pose("r1"), b"own")]


def test_a_robot_cannot_publish_on_the_edges_keys(mtls: Net) -> None:
    edge, r1, r2 = mtls.join(EDGE_CN), mtls.join("r1"), mtls.join("r2")
    r2_inboxes = [subscribed(r2, k) for k in (KEYS.route("r2"), KEYS.map(), KEYS.fleet_view())]
    requests = subscribed(edge, KEYS.all_robots("goal"))  # type: ignore[arg-type]
    settle()
    r1.put(KEYS.route("r2"), b"spoofed")
    r1.put(KEYS.map(), b"spoofed")
    r1.put(KEYS.fleet_view(), b"spoofed")
    r1.put(KEYS.goal("r2"), b"spoofed")  # goals are the client role's
    time.sleep(QUIET_S)
    assert [len(i) for i in r2_inboxes] == [0, 0, 0]
    assert len(requests) == 0
    edge.put(KEYS.map(), b"map")
    assert [s.payload for s in wait_for(r2_inboxes[1], lambda s: True, ARRIVE_S)] == [b"map"]
    # a robot cannot serve the edge's clock or metrics either
    r1.serve(KEYS.metrics(), lambda key, payload: b"fake")
    client = mtls.join(CLIENT_CN)
    settle()
    assert client.query(KEYS.metrics(), timeout_s=1.0) == []


def test_a_robot_cannot_read_another_robots_route_or_poses(mtls: Net) -> None:
    edge, r1, r2 = mtls.join(EDGE_CN), mtls.join("r1"), mtls.join("r2")
    theirs = subscribed(r1, KEYS.route("r2"))
    every_route = subscribed(r1, KEYS.all_robots("route"))  # type: ignore[arg-type]
    every_pose = subscribed(r1, KEYS.all_robots("pose"))  # type: ignore[arg-type]
    own = subscribed(r1, KEYS.route("r1"))
    settle()
    edge.put(KEYS.route("r2"), b"r2 route")
    r2.put(KEYS.pose("r2"), pose("r2"))
    edge.put(KEYS.route("r1"), b"r1 route")
    assert [s.payload for s in wait_for(own, lambda s: True, ARRIVE_S)] == [b"r1 route"]
    time.sleep(QUIET_S)
    assert (len(theirs), len(every_pose)) == (0, 0)
    # the router did not take the wildcard subscription; r1's session hands its own route to every
    # local subscriber that matches, so that one is all the wildcard sees
    assert [(s.key, s.payload) for s in every_route.drain()] == [(KEYS.route("r1"), b"r1 route")]


def test_the_client_role_sends_goals_and_reads_state_but_speaks_for_no_robot(mtls: Net) -> None:
    edge, client, r1 = mtls.join(EDGE_CN), mtls.join(CLIENT_CN), mtls.join("r1")
    goals = subscribed(edge, KEYS.all_robots("goal"))  # type: ignore[arg-type]
    poses = subscribed(edge, KEYS.all_robots("pose"))  # type: ignore[arg-type]
    state = subscribed(client, KEYS.all_robots("pose"))  # type: ignore[arg-type]
    routes = subscribed(client, KEYS.all_robots("route"))  # type: ignore[arg-type]
    settle()
    client.put(KEYS.pose("r1"), b"spoofed")
    client.put(KEYS.goal("r1"), b"goal")
    assert [s.payload for s in wait_for(goals, lambda s: True, ARRIVE_S)] == [b"goal"]
    r1.put(KEYS.pose("r1"), b"real")
    # the edge gets the robot's pose only; the client's own session loops its put back to itself
    assert [s.payload for s in wait_for(poses, lambda s: s.payload == b"real", ARRIVE_S)] == [b"real"]
    assert [s.payload for s in wait_for(state, lambda s: s.payload == b"real", ARRIVE_S)][-1] == b"real"
    edge.put(KEYS.route("r1"), b"route")
    time.sleep(QUIET_S)
    assert len(routes) == 0


def sighting(rid: str, seq: int) -> bytes:
    return encode(Sightings(rid, seq, time.time_ns(), 1.0, 2.0, [(1.5, 2.0)], []))


def test_a_late_edge_gets_a_robots_sightings_history_through_the_router(mtls: Net) -> None:
    # zenoh-ext's machinery lives under <key>/@adv/...: the cache's queryable, the publisher's liveliness
    # token, its heartbeat; the subscriber queries and watches there (deploy/zenoh ACL, docs/deployment.md)
    r1 = mtls.join("r1")
    pub = r1.reliable_publisher(KEYS.sightings("r1"), history=16)
    sent = [sighting("r1", i) for i in range(3)]
    for payload in sent:
        pub.put(payload)
    settle()
    edge = mtls.join(EDGE_CN)
    inbox: Inbox[Received] = Inbox()
    edge.subscribe_reliable(KEYS.all_robots("sightings"), inbox)  # type: ignore[arg-type]
    got = wait_for(inbox, lambda s: s.payload == sent[-1], ARRIVE_S)
    assert [(s.key, s.payload) for s in got] == [(KEYS.sightings("r1"), p) for p in sent]
    live = sighting("r1", 3)
    pub.put(live)
    assert [s.payload for s in wait_for(inbox, lambda s: True, ARRIVE_S)] == [live]
    # the edge's own repair (edge_server.ledger) asks r1's cache again: the same rules let it through
    edge.fetch_history(KEYS.sightings("r1"), inbox, newest=2)  # type: ignore[arg-type]
    got = wait_for(inbox, lambda s: s.payload == live, ARRIVE_S)
    assert [(s.key, s.payload) for s in got] == [(KEYS.sightings("r1"), p) for p in (sent[-1], live)]


def test_a_robot_cannot_serve_or_read_another_robots_sightings_history(mtls: Net) -> None:
    r1, r2 = mtls.join("r1"), mtls.join("r2")
    fake = r2.reliable_publisher(KEYS.sightings("r1"), history=16)  # r2 poses as r1's cache
    for i in range(3):
        fake.put(sighting("r1", 100 + i))
    real = r1.reliable_publisher(KEYS.sightings("r1"), history=16)
    sent = [sighting("r1", i) for i in range(3)]
    for payload in sent:
        real.put(payload)
    settle()
    # r2 cannot ask r1's cache either
    assert r2.query(f"{KEYS.sightings('r1')}/@adv/pub/**", timeout_s=QUIET_S) == []
    edge = mtls.join(EDGE_CN)
    inbox: Inbox[Received] = Inbox()
    edge.subscribe_reliable(KEYS.all_robots("sightings"), inbox)  # type: ignore[arg-type]
    got = wait_for(inbox, lambda s: False, ARRIVE_S / 2)
    assert [s.payload for s in got] == sent  # r1's history only, nothing of r2's
    fake.put(sighting("r1", 200))
    real.put(live := sighting("r1", 3))
    got = wait_for(inbox, lambda s: s.payload == live, ARRIVE_S)
    time.sleep(QUIET_S)
    assert [s.payload for s in [*got, *inbox.drain()]] == [live]


# --- user/password -----------------------------------------------------------------------------------------


def test_user_password_right_password_works_with_the_same_access_rules(usrpwd: Net) -> None:
    edge, r1 = usrpwd.join(EDGE_CN), usrpwd.join("r1")
    seen = robot_keys(edge)
    settle()
    r1.put(KEYS.pose("r2"), b"spoofed")
    r1.put(KEYS.pose("r1"), b"own")
    got = wait_for(seen, lambda s: True, ARRIVE_S)
    assert [(s.key, s.payload) for s in got] == [(KEYS.pose("r1"), b"own")]


def test_user_password_wrong_or_missing_password_cannot_connect(usrpwd: Net, tmp_path: Path) -> None:
    wrong = tmp_path / "wrong.password"
    wrong.write_text("not-the-password\n")
    with pytest.raises(Exception, match="Unable to connect"):
        usrpwd.join("r1", password_file=wrong)
    # r2's password does not open r1's account
    with pytest.raises(Exception, match="Unable to connect"):
        usrpwd.join("r1", password_file=usrpwd.pki.password_file("r2"))
    plain = ConnectionConfig(mode="client", connect=(usrpwd.endpoint,))
    with pytest.raises(Exception, match="Unable to connect"):
        open_transport(plain)


def test_security_flags_need_an_identity() -> None:
    with pytest.raises(ValueError, match="--identity"):
        security_json5(mode="client", identity=None, tls_dir=Path("/certs"), password_file=None)
    inserts = dict(security_json5(mode="router", identity="router", tls_dir=Path("/c"), password_file=None))
    assert inserts["transport/link/tls/listen_certificate"] == '"/c/router.pem"'
    assert inserts["transport/link/tls/enable_mtls"] == "true"
