"""The link emulator measured through itself: delay, jitter order, bandwidth, exact byte counts, cuts, the
CLI as a process, and a real Zenoh client reaching a router through it."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import socketserver
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import shared.linkemu
from shared.linkemu import LinkEmulator, LinkProfile
from shared.transport import ConnectionConfig, Inbox, Received, ZenohTransport, open_transport
from tests.support.fleet import free_port
from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(60)

SOCK_TIMEOUT_S = 5.0
REPLY_BYTES = 12_345


def wait_for(predicate: Callable[[], bool], *, timeout_s: float = SOCK_TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


class _Echo(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        self.request.settimeout(SOCK_TIMEOUT_S)
        with contextlib.suppress(OSError):
            while data := self.request.recv(65536):
                self.request.sendall(data)


class _SinkThenReply(socketserver.BaseRequestHandler):
    """Reads to end of stream, then sends REPLY_BYTES bytes and an 8-byte count of what it read."""

    def handle(self) -> None:
        self.request.settimeout(SOCK_TIMEOUT_S)
        n = 0
        while data := self.request.recv(65536):
            n += len(data)
        self.request.sendall(b"r" * (REPLY_BYTES - 8) + n.to_bytes(8, "big"))


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    block_on_close = False


@pytest.fixture
def server_factory() -> Iterator[Callable[[type[socketserver.BaseRequestHandler]], int]]:
    started: list[tuple[_Server, threading.Thread]] = []

    def make(handler: type[socketserver.BaseRequestHandler]) -> int:
        srv = _Server(("127.0.0.1", 0), handler)
        th = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        th.start()
        started.append((srv, th))
        return int(srv.server_address[1])

    try:
        yield make
    finally:
        for srv, th in started:
            srv.shutdown()
            srv.server_close()
            th.join(SOCK_TIMEOUT_S)


@pytest.fixture
def proxy(server_factory: Callable[..., int]) -> Iterator[Callable[..., LinkEmulator]]:
    """proxy(profile, handler=_Echo) -> a started LinkEmulator in front of a fresh server."""
    emus: list[LinkEmulator] = []

    def make(profile: LinkProfile, handler: type[socketserver.BaseRequestHandler] = _Echo) -> LinkEmulator:
        emu = LinkEmulator(upstream=("127.0.0.1", server_factory(handler)), profile=profile)
        emus.append(emu)
        emu.start()
        return emu

    try:
        yield make
    finally:
        for emu in emus:
            emu.stop()


def connect(emu: LinkEmulator) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", emu.port), timeout=SOCK_TIMEOUT_S)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def recv_exactly(s: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        data = s.recv(n - len(buf))
        if not data:
            raise ConnectionError(f"closed after {len(buf)} of {n} bytes")
        buf += data
    return bytes(buf)


def recv_all(s: socket.socket) -> bytes:
    buf = bytearray()
    while data := s.recv(65536):
        buf += data
    return bytes(buf)


def round_trip_s(s: socket.socket, payload: bytes = b"x" * 64) -> float:
    t0 = time.perf_counter()
    s.sendall(payload)
    assert recv_exactly(s, len(payload)) == payload
    return time.perf_counter() - t0


def assert_link_reset(s: socket.socket) -> None:
    """The connection was dropped: a read gives an error or end of stream (never a hang)."""
    try:
        s.sendall(b"ping")
        assert s.recv(16) == b""
    except OSError:
        pass


# --- delay, jitter, bandwidth -------------------------------------------------------------------------


def test_round_trip_adds_twice_the_one_way_delay(proxy: Callable[..., LinkEmulator]) -> None:
    fast, slow = proxy(LinkProfile()), proxy(LinkProfile(delay_ms=50))
    with connect(fast) as a, connect(slow) as b:
        base_s = min(round_trip_s(a) for _ in range(3))
        rtts_s = sorted(round_trip_s(b) for _ in range(5))
    assert base_s < 0.02
    assert 0.095 <= rtts_s[len(rtts_s) // 2] <= 0.200, rtts_s


def test_delay_does_not_cut_throughput(proxy: Callable[..., LinkEmulator]) -> None:
    emu = proxy(LinkProfile(delay_ms=50), _SinkThenReply)
    payload = os.urandom(1_000_000)
    with connect(emu) as s:
        t0 = time.perf_counter()
        s.sendall(payload)
        s.shutdown(socket.SHUT_WR)
        reply = recv_all(s)
        elapsed_s = time.perf_counter() - t0
    assert int.from_bytes(reply[-8:], "big") == len(payload)
    # 50 ms each way plus copying; a per-chunk sleep would take 50 ms x (1 MB / 64 kB) = 0.8 s and more
    assert 0.1 <= elapsed_s < 0.6, elapsed_s


@pytest.mark.parametrize("distribution", ["uniform", "normal"])
def test_jitter_never_reorders_bytes(proxy: Callable[..., LinkEmulator], distribution: str) -> None:
    emu = proxy(LinkProfile(delay_ms=10, jitter_ms=10, jitter_distribution=distribution, seed=7))  # type: ignore[arg-type]
    sent = b"".join(i.to_bytes(4, "big") for i in range(300))
    with connect(emu) as s:
        for i in range(0, len(sent), 4):  # one small chunk at a time, so each gets its own jitter
            s.sendall(sent[i : i + 4])
            time.sleep(0.001)
        assert recv_exactly(s, len(sent)) == sent


def test_bandwidth_limit_holds(proxy: Callable[..., LinkEmulator]) -> None:
    emu = proxy(LinkProfile(bandwidth_kbps=800), _SinkThenReply)
    payload = b"b" * 200_000
    with connect(emu) as s:
        t0 = time.perf_counter()
        s.sendall(payload)
        s.shutdown(socket.SHUT_WR)
        reply = recv_all(s)
        elapsed_s = time.perf_counter() - t0
    assert int.from_bytes(reply[-8:], "big") == len(payload)
    assert 1.4 <= elapsed_s <= 2.6, elapsed_s  # 200 kB at 100 kB/s = 2 s (+ the 12 kB reply: 0.12 s)


# --- byte counts and stats ----------------------------------------------------------------------------


def test_bytes_are_counted_exactly_each_way(proxy: Callable[..., LinkEmulator]) -> None:
    emu = proxy(LinkProfile(delay_ms=5), _SinkThenReply)
    sizes = [54_321, 1]
    for n in sizes:
        with connect(emu) as s:
            s.sendall(b"u" * n)
            s.shutdown(socket.SHUT_WR)
            reply = recv_all(s)
        assert len(reply) == REPLY_BYTES and int.from_bytes(reply[-8:], "big") == n
    assert wait_for(lambda: emu.stats()["connections_open"] == 0)
    st = emu.stats()
    assert (st["bytes_up"], st["bytes_down"]) == (sum(sizes), REPLY_BYTES * len(sizes))
    assert st["connections"] == 2 and st["link_up"] and st["cuts_done"] == 0
    assert [(c["bytes_up"], c["bytes_down"]) for c in st["per_connection"]] == [
        (n, REPLY_BYTES) for n in sizes
    ]


def test_stats_read_while_running_are_consistent(proxy: Callable[..., LinkEmulator]) -> None:
    emu = proxy(LinkProfile(bandwidth_kbps=8000))
    snapshots: list[dict[str, object]] = []
    done = threading.Event()

    def poll() -> None:
        while not done.is_set():
            snapshots.append(emu.stats())
            time.sleep(0.005)

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    try:
        with connect(emu) as s:
            payload = b"e" * 100_000
            s.sendall(payload)
            assert recv_exactly(s, len(payload)) == payload
    finally:
        done.set()
        poller.join(SOCK_TIMEOUT_S)
    assert len(snapshots) > 5
    ups = [int(str(st["bytes_up"])) for st in snapshots]
    assert ups == sorted(ups) and ups[-1] == 100_000
    for st in snapshots:
        per = st["per_connection"]
        assert isinstance(per, list)
        assert st["bytes_up"] == sum(c["bytes_up"] for c in per)
        assert int(str(st["bytes_down"])) <= int(
            str(st["bytes_up"])
        )  # an echo cannot return more than it got


# --- cuts ---------------------------------------------------------------------------------------------


def test_cut_drops_the_link_and_it_comes_back(proxy: Callable[..., LinkEmulator]) -> None:
    emu = proxy(LinkProfile())
    with connect(emu) as s:
        round_trip_s(s)
        emu.cut(0.5)
        assert not emu.stats()["link_up"]
        assert_link_reset(s)
    try:  # accepted, then reset at once: connect itself may already see the RST
        during = connect(emu)
    except ConnectionResetError:
        pass
    else:
        with during:
            assert_link_reset(during)
    assert wait_for(lambda: emu.stats()["link_up"], timeout_s=2.0)
    with connect(emu) as after:
        round_trip_s(after)
    st = emu.stats()
    assert st["cuts_started"] == st["cuts_done"] == 1
    assert st["connections_refused"] >= 1 and st["connections"] == 2


def test_scheduled_cut_happens_on_time() -> None:
    profile = LinkProfile(cuts=((0.3, 0.4),))
    with (
        socket.create_server(("127.0.0.1", 0)) as upstream,
        LinkEmulator(upstream=upstream.getsockname()[:2], profile=profile) as emu,
    ):
        t0 = time.monotonic()  # just after start: the cut is due 0.3 s later, for 0.4 s
        assert emu.stats()["link_up"]
        assert wait_for(lambda: not emu.stats()["link_up"], timeout_s=2.0)
        down_s = time.monotonic() - t0
        assert wait_for(lambda: emu.stats()["link_up"], timeout_s=2.0)
        up_s = time.monotonic() - t0
        assert emu.stats()["cuts_done"] == 1
    assert 0.2 <= down_s <= 0.45 and 0.6 <= up_s <= 0.9, (down_s, up_s)


def test_random_cuts_are_deterministic_for_a_seed() -> None:
    def first(profile: LinkProfile, n: int = 6) -> list[tuple[float, float]]:
        it = profile.iter_cuts()
        return [next(it) for _ in range(n)]

    p = LinkProfile(cuts=((2.0, 1.0),), random_cut_mean_interval_s=5.0, random_cut_duration_s=0.5, seed=3)
    cuts = first(p)
    assert cuts == first(LinkProfile(**{**p.__dict__}))
    assert cuts != first(LinkProfile(**{**p.__dict__, "seed": 4}))
    assert (2.0, 1.0) in cuts and [c[0] for c in cuts] == sorted(c[0] for c in cuts)
    assert list(LinkProfile(cuts=((5.0, 1.0), (1.0, 2.0))).iter_cuts()) == [(1.0, 2.0), (5.0, 1.0)]


@pytest.mark.parametrize(
    "kwargs",
    [{"delay_ms": -1}, {"bandwidth_kbps": 0}, {"cuts": ((1.0, 0.0),)}, {"random_cut_mean_interval_s": 0}],
)
def test_bad_profiles_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        LinkProfile(**kwargs)  # type: ignore[arg-type]


def test_public_api_is_all() -> None:
    public = {n for n in vars(shared.linkemu) if not n.startswith("_")} - {"annotations"}
    defined = {n for n in public if getattr(getattr(shared.linkemu, n), "__module__", "") == "shared.linkemu"}
    assert set(shared.linkemu.__all__) >= defined


# --- the CLI as a process -----------------------------------------------------------------------------


def test_cli_forwards_and_writes_stats_on_sigint(server_factory: Callable[..., int], tmp_path: Path) -> None:
    upstream_port, port = server_factory(_Echo), free_port()
    stats_file = tmp_path / "stats.json"
    cmd = [sys.executable, "-m", "edgefleet", "link", "--listen", f"127.0.0.1:{port}"]
    cmd += ["--upstream", f"127.0.0.1:{upstream_port}", "--delay-ms", "5", "--cut", "100:1"]
    cmd += ["--stats-file", str(stats_file), "--stats-period-s", "0.05"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(stats_file.exists, timeout_s=20.0), f"link CLI not ready (exit {proc.poll()})"
        with socket.create_connection(("127.0.0.1", port), timeout=SOCK_TIMEOUT_S) as s:
            s.sendall(b"hello")
            assert recv_exactly(s, 5) == b"hello"
        # rewritten every 50 ms while it runs (the default is every second)
        assert wait_for(lambda: json.loads(stats_file.read_text())["bytes_up"] == 5, timeout_s=0.8)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    final = json.loads(out)
    assert final["bytes_up"] == final["bytes_down"] == 5 and final["connections"] == 1
    assert json.loads(stats_file.read_text())["bytes_up"] == 5


def test_cli_refuses_a_bad_stats_period() -> None:
    cmd = [sys.executable, "-m", "edgefleet", "link", "--stats-period-s", "0"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "--stats-period-s must be in [0.01, 3600], got 0" in proc.stderr


# --- real Zenoh through the link ----------------------------------------------------------------------


def put_until_received(sender: ZenohTransport, key: str, payload: bytes, inbox: Inbox[Received]) -> bool:
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        sender.put(key, payload)
        item = inbox.get(0.05)
        if item is not None and item.payload == payload:
            return True
    return False


def test_zenoh_client_reaches_the_router_through_the_link() -> None:
    router_port = free_port()
    opened: list[ZenohTransport] = []
    emu = LinkEmulator(upstream=("127.0.0.1", router_port), profile=LinkProfile(delay_ms=10))
    try:
        router = open_transport(ConnectionConfig(mode="router", listen=(f"tcp/127.0.0.1:{router_port}",)))
        opened.append(router)
        port = emu.start()
        client = open_transport(
            ConnectionConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",), lease_s=1.0)
        )
        opened.append(client)
        inbox: Inbox[Received] = Inbox()
        router.subscribe("linkemu/test", inbox)
        payload = b"p" * 1000
        assert put_until_received(client, "linkemu/test", payload, inbox)
        st = emu.stats()
        assert st["bytes_up"] > len(payload) and st["bytes_down"] > 0 and st["connections"] >= 1

        emu.cut(0.5)  # the client's session is reset and must reconnect by itself after the cut
        assert wait_for(lambda: emu.stats()["link_up"], timeout_s=2.0)
        inbox.drain()
        assert put_until_received(client, "linkemu/test", b"again", inbox)
        assert emu.stats()["connections"] >= 2
    finally:
        for t in reversed(opened):
            t.close()
        emu.stop()
