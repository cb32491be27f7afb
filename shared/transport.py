"""The transport seam: every use of Zenoh in edgefleet is in this module.

Programs open a `Transport` from a `ConnectionConfig` (flags or a Zenoh config file) and talk to it in
plain bytes: publish, subscribe into an `Inbox` (a bounded queue the program drains in its own loop, so
no project code ever runs inside a Zenoh callback), declare and watch liveliness tokens, serve and send
queries. `shared.membus` implements the same interface in memory, so planning, fusion and control are
tested without a network.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, Literal, Protocol, TypeVar

import zenoh

log = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")
DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"

T = TypeVar("T")


@dataclass(frozen=True)
class ConnectionConfig:
    """How a program joins the Zenoh network.

    `config_file` is a Zenoh JSON5 config; the other fields override it when set. Multicast scouting is
    off unless asked for (docker networks do not carry it, and tests must not find strangers).
    `lease_s` sets `transport.link.tx.lease`: how soon peers notice this process frozen.
    """

    mode: Mode = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    multicast_scouting: bool = False
    lease_s: float | None = None
    extra_json5: tuple[tuple[str, str], ...] = ()  # (key, json5 value) pairs inserted last

    def to_zenoh(self) -> zenoh.Config:
        """The Zenoh config this describes (raises ValueError naming the file or key that is wrong)."""
        if self.config_file is not None:
            try:
                conf = zenoh.Config.from_file(str(self.config_file))
            except Exception as err:  # zenoh raises its own ZError with the parser's message
                raise ValueError(f"{self.config_file}: not a valid Zenoh config: {err}") from err
        else:
            conf = zenoh.Config()
        inserts: list[tuple[str, str]] = [("mode", json.dumps(self.mode))]
        if self.connect:
            inserts.append(("connect/endpoints", json.dumps(list(self.connect))))
        if self.listen:
            inserts.append(("listen/endpoints", json.dumps(list(self.listen))))
        inserts.append(("scouting/multicast/enabled", json.dumps(self.multicast_scouting)))
        if self.lease_s is not None:
            inserts.append(("transport/link/tx/lease", json.dumps(int(self.lease_s * 1000))))
        inserts.extend(self.extra_json5)
        for key, value in inserts:
            try:
                conf.insert_json5(key, value)
            except Exception as err:
                raise ValueError(f"Zenoh config key {key!r} = {value}: {err}") from err
        return conf


def add_connection_flags(parser: argparse.ArgumentParser, *, default_mode: Mode = "client") -> None:
    """Add `--connect`, `--listen`, `--config`, `--mode` (the flags every edgefleet program takes)."""
    g = parser.add_argument_group("Zenoh connection")
    g.add_argument("--mode", choices=MODES, default=default_mode, help=f"Zenoh mode (default {default_mode})")
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to connect to, e.g. {DEFAULT_ROUTER_ENDPOINT} (repeatable)",
    )
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="endpoint to listen on")
    g.add_argument("--config", type=Path, default=None, metavar="FILE", help="Zenoh JSON5 config file")


def connection_from_args(args: argparse.Namespace, *, lease_s: float | None = None) -> ConnectionConfig:
    """The ConnectionConfig of parsed `add_connection_flags` arguments."""
    connect = tuple(args.connect)
    if not connect and args.config is None and args.mode == "client":
        connect = (DEFAULT_ROUTER_ENDPOINT,)
    return ConnectionConfig(
        mode=args.mode,
        connect=connect,
        listen=tuple(args.listen),
        config_file=args.config,
        lease_s=lease_s,
    )


@dataclass(frozen=True)
class Received:
    """One sample: its key, its payload, and when this process received it (time.time_ns())."""

    key: str
    payload: bytes
    received_ns: int


@dataclass(frozen=True)
class PresenceEvent:
    """A liveliness token appeared (alive) or disappeared."""

    key: str
    alive: bool
    received_ns: int


class Inbox(Generic[T]):
    """A bounded FIFO fed by transport callbacks and drained by the program's own loop.

    When full, the oldest item is dropped and counted (`dropped`): a slow consumer loses stale data, it
    never stalls the network thread.
    """

    def __init__(self, maxlen: int = 10_000) -> None:
        self._items: collections.deque[T] = collections.deque(maxlen=maxlen)
        self._cv = threading.Condition()
        self.dropped = 0

    def push(self, item: T) -> None:
        with self._cv:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            self._cv.notify()

    def drain(self, max_items: int | None = None) -> list[T]:
        """Everything queued (or the oldest `max_items`), without waiting."""
        with self._cv:
            n = len(self._items) if max_items is None else min(max_items, len(self._items))
            return [self._items.popleft() for _ in range(n)]

    def get(self, timeout_s: float) -> T | None:
        """The oldest item, waiting at most `timeout_s`; None on timeout."""
        with self._cv:
            if not self._items:
                self._cv.wait(timeout_s)
            return self._items.popleft() if self._items else None

    def __len__(self) -> int:
        return len(self._items)


class Handle(Protocol):
    """Something declared on a transport (subscriber, token, queryable) that can be undeclared."""

    def close(self) -> None: ...


class Publisher(Protocol):
    def put(self, payload: bytes) -> None: ...

    def close(self) -> None: ...


QueryHandler = Callable[[str, bytes], bytes | None]
"""Answers a query (key, payload) with a reply payload, or None for no reply. Runs on the network thread:
it must return at once (answer from a snapshot, never block)."""


class Transport(Protocol):
    """What edgefleet programs need from the network, in bytes."""

    def publisher(self, key: str, *, droppable: bool = False) -> Publisher:
        """A publisher on `key`. Droppable samples (poses) are dropped under congestion, the others wait."""
        ...

    def put(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, key_expr: str, inbox: Inbox[Received]) -> Handle: ...

    def declare_token(self, key: str) -> Handle:
        """A liveliness token: alive while the handle (or the transport) stays open."""
        ...

    def watch_presence(self, key_expr: str, inbox: Inbox[PresenceEvent]) -> Handle:
        """Liveliness changes under `key_expr`, starting with the tokens alive now (history)."""
        ...

    def serve(self, key: str, handler: QueryHandler) -> Handle: ...

    def query(self, selector: str, payload: bytes = b"", *, timeout_s: float = 1.0) -> list[Received]: ...

    def close(self) -> None: ...


def _bytes(payload: zenoh.ZBytes | None) -> bytes:
    return b"" if payload is None else payload.to_bytes()


_Declared = zenoh.Subscriber[None] | zenoh.LivelinessToken | zenoh.Queryable[None] | zenoh.Publisher


class _ZenohHandle:
    def __init__(self, obj: _Declared) -> None:
        self._obj = obj
        self._closed = False

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._obj.undeclare()  # type: ignore[no-untyped-call]
            except Exception as err:  # already gone with its session
                log.debug("undeclare: %s", err)


class _ZenohPublisher(_ZenohHandle):
    def __init__(self, pub: zenoh.Publisher) -> None:
        super().__init__(pub)
        self._pub = pub

    def put(self, payload: bytes) -> None:
        self._pub.put(payload)


@dataclass
class ZenohTransport:
    """A `Transport` over one Zenoh session. Close it (or use it as a context manager): a process with an
    unclosed session and a callback subscriber hangs at exit."""

    session: zenoh.Session
    _handles: list[_ZenohHandle] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def _keep(self, handle: _ZenohHandle) -> _ZenohHandle:
        with self._lock:
            self._handles.append(handle)
        return handle

    def publisher(self, key: str, *, droppable: bool = False) -> Publisher:
        cc = zenoh.CongestionControl.DROP if droppable else zenoh.CongestionControl.BLOCK
        pub = self.session.declare_publisher(key, congestion_control=cc)
        handle = _ZenohPublisher(pub)
        self._keep(handle)
        return handle

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def subscribe(self, key_expr: str, inbox: Inbox[Received]) -> Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            inbox.push(Received(str(sample.key_expr), _bytes(sample.payload), time.time_ns()))

        return self._keep(_ZenohHandle(self.session.declare_subscriber(key_expr, on_sample)))

    def declare_token(self, key: str) -> Handle:
        return self._keep(_ZenohHandle(self.session.liveliness().declare_token(key)))

    def watch_presence(self, key_expr: str, inbox: Inbox[PresenceEvent]) -> Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            inbox.push(PresenceEvent(str(sample.key_expr), alive, time.time_ns()))

        sub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        return self._keep(_ZenohHandle(sub))

    def serve(self, key: str, handler: QueryHandler) -> Handle:
        def on_query(query: zenoh.Query) -> None:
            try:
                reply = handler(str(query.key_expr), _bytes(query.payload))
            except Exception:
                log.exception("query handler for %s failed", key)
                return
            if reply is not None:
                query.reply(key, reply)

        return self._keep(_ZenohHandle(self.session.declare_queryable(key, on_query)))

    def query(self, selector: str, payload: bytes = b"", *, timeout_s: float = 1.0) -> list[Received]:
        out: list[Received] = []
        for reply in self.session.get(selector, payload=payload or None, timeout=timeout_s):
            if reply.ok is not None:
                out.append(Received(str(reply.ok.key_expr), _bytes(reply.ok.payload), time.time_ns()))
        return out

    def close(self) -> None:
        with self._lock:
            handles, self._handles = self._handles, []
        for h in reversed(handles):
            h.close()
        if not self.session.is_closed():
            self.session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_transport(conn: ConnectionConfig) -> ZenohTransport:
    """Open a Zenoh session as `conn` says (a `router` mode session is a real Zenoh router)."""
    return ZenohTransport(zenoh.open(conn.to_zenoh()))


def init_logging() -> None:
    """Route Zenoh's own Rust logs to warnings only (its default is silent unless RUST_LOG is set)."""
    try:
        zenoh.init_log_from_env_or("warn")
    except Exception as err:  # already initialised in this process
        log.debug("zenoh logging: %s", err)


def key_matches(key_expr: str, key: str) -> bool:
    """Whether concrete `key` matches `key_expr` (Zenoh's `*` = one chunk, `**` = any number of chunks)."""
    return _match(key_expr.split("/"), key.split("/"))


def _match(pattern: Sequence[str], chunks: Sequence[str]) -> bool:
    if not pattern:
        return not chunks
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, chunks[i:]) for i in range(len(chunks) + 1))
    if not chunks:
        return False
    return (head == "*" or head == chunks[0]) and _match(rest, chunks[1:])


__all__ = [
    "DEFAULT_ROUTER_ENDPOINT",
    "MODES",
    "ConnectionConfig",
    "Handle",
    "Inbox",
    "Mode",
    "PresenceEvent",
    "Publisher",
    "QueryHandler",
    "Received",
    "Transport",
    "ZenohTransport",
    "add_connection_flags",
    "connection_from_args",
    "init_logging",
    "key_matches",
    "open_transport",
]
