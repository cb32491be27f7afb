"""The transport seam: every use of Zenoh in edgefleet is in this module.

Programs open a `Transport` from a `ConnectionConfig` (flags or a Zenoh config file) and talk to it in
plain bytes: publish, subscribe into an `Inbox` (a bounded queue the program drains in its own loop, so
no project code ever runs inside a Zenoh callback), declare and watch liveliness tokens, serve and send
queries. `shared.membus` implements the same interface in memory, so planning, fusion and control are
tested without a network.

Reliable keys (sightings) use zenoh-ext: a `reliable_publisher` is an AdvancedPublisher that keeps its
last `history` samples, numbers them (sample-miss detection) and sends a heartbeat with the newest
number; a `subscribe_reliable` subscriber is an AdvancedSubscriber that asks every publisher's cache for
its history when it (or a later publisher) appears, and fetches again what it missed (a link cut, an
outage of its own) when a newer sample or a heartbeat shows a gap. The sample numbers de-duplicate, so
timestamping is not needed in client sessions (only a cache without miss detection would need it).
Everything zenoh-ext declares sits under the published key: `<key>/@adv/pub/<zid>/<eid>/_` (liveliness
token, cache queryable, heartbeat), which access-control rules must allow explicitly (`*` and `**` never
match an `@` chunk).
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, Literal, Protocol, TypeVar

import zenoh
import zenoh.ext

log = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")
DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
SIGHTINGS_HISTORY = 256  # sightings a robot keeps for the edge (robot_agent AgentConfig.sightings_history)
FETCH_TIMEOUT_S = 2.0  # a `fetch_history` query's: the replies that come later are not waited for
RELIABLE_HEARTBEAT_S = 0.5  # how soon a subscriber learns it missed a reliable publisher's last sample

T = TypeVar("T")


@dataclass(frozen=True)
class ConnectionConfig:
    """How a program joins the Zenoh network.

    `config_file` is a Zenoh JSON5 config; the other fields override it when set. Multicast scouting is
    off unless asked for (docker networks do not carry it, and tests must not find strangers).
    `lease_s` sets `transport.link.tx.lease`: how soon peers notice this process frozen. `net_priority`
    (1-99; 0 leaves them as they are) runs this process's Zenoh network threads under SCHED_FIFO at that
    priority once the session is open (`prioritize_network_threads`).
    """

    mode: Mode = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    multicast_scouting: bool = False
    lease_s: float | None = None
    extra_json5: tuple[tuple[str, str], ...] = ()  # (key, json5 value) pairs inserted last
    net_priority: int = 0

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
    g.add_argument(
        "--identity",
        default=None,
        metavar="NAME",
        help="who this program is to a secured router: its certificate (--tls-dir) or user name",
    )
    g.add_argument(
        "--tls-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="mutual TLS with DIR/ca.pem and DIR/<identity>.pem/.key (from `edgefleet certs`)",
    )
    g.add_argument(
        "--password-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="user/password auth: this identity's password (router mode: the user:password dictionary)",
    )
    add_net_priority_flag(
        g,
        default=0,
        help="run this process's Zenoh network threads under SCHED_FIFO at this priority, so a message "
        "is sent or taken in at once on a busy host (needs CAP_SYS_NICE; default 0: normal priority)",
    )


def add_net_priority_flag(g: argparse._ActionsContainer, *, default: int, help: str) -> None:
    """`--net-priority 0-99`: every program's (`add_connection_flags`) and the benchmarks' that pass it on."""
    g.add_argument(
        "--net-priority", type=int, default=default, choices=range(0, 100), metavar="0-99", help=help
    )


def add_loop_priority_flag(g: argparse._ActionsContainer, *, default: int, help: str) -> None:
    """`--loop-priority 0-99`: `edgefleet robot`'s control loop, and the benchmarks' that pass it on."""
    g.add_argument(
        "--loop-priority", type=int, default=default, choices=range(0, 100), metavar="0-99", help=help
    )


def loop_priority_problem(loop_priority: int, net_priority: int) -> str | None:
    """What is wrong with running a control loop at `loop_priority` beside network threads at
    `net_priority` (0: not raised), or None."""
    if loop_priority and net_priority and loop_priority >= net_priority:
        return (
            f"--loop-priority ({loop_priority}) must be below --net-priority ({net_priority}): "
            "a loop at or above them holds up the network threads that carry its own messages"
        )
    return None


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
        extra_json5=security_json5(
            mode=args.mode,
            identity=getattr(args, "identity", None),
            tls_dir=getattr(args, "tls_dir", None),
            password_file=getattr(args, "password_file", None),
        ),
        net_priority=getattr(args, "net_priority", 0),
    )


def security_json5(
    *, mode: Mode, identity: str | None, tls_dir: Path | None, password_file: Path | None
) -> tuple[tuple[str, str], ...]:
    """Config inserts for `--identity`, `--tls-dir` and `--password-file` (ValueError if incomplete).

    `tls_dir` is laid out as `edgefleet certs` writes it: DIR/ca.pem and DIR/<identity>.pem/.key. A router
    presents its certificate on its listeners and demands one from every client (mutual TLS); a client or
    peer presents its own (Zenoh sends none unless `enable_mtls` is set on its side too). A router's
    `password_file` is the user:password dictionary; anyone else's holds its own password (kept out of
    the command line, where `ps` would show it).
    """
    inserts: list[tuple[str, str]] = []
    if (tls_dir is not None or (password_file is not None and mode != "router")) and not identity:
        raise ValueError("--tls-dir and --password-file need --identity NAME")
    if tls_dir is not None and identity:
        side = "listen" if mode == "router" else "connect"
        tls = "transport/link/tls"
        inserts += [
            (f"{tls}/root_ca_certificate", json.dumps(str(tls_dir / "ca.pem"))),
            (f"{tls}/{side}_certificate", json.dumps(str(tls_dir / f"{identity}.pem"))),
            (f"{tls}/{side}_private_key", json.dumps(str(tls_dir / f"{identity}.key"))),
            (f"{tls}/enable_mtls", "true"),
        ]
    if password_file is not None:
        usrpwd = "transport/auth/usrpwd"
        if mode == "router":
            inserts.append((f"{usrpwd}/dictionary_file", json.dumps(str(password_file))))
        else:
            try:
                password = password_file.read_text().strip()
            except OSError as err:
                raise ValueError(f"--password-file {password_file}: {err}") from err
            inserts += [
                (f"{usrpwd}/user", json.dumps(identity)),
                (f"{usrpwd}/password", json.dumps(password)),
            ]
    return tuple(inserts)


@dataclass(frozen=True)
class Received:
    """One sample: its key, its payload, and when this process received it (time.time_ns()).

    `routed_ns`, from a subscription that asked for it (`ZenohTransport.subscribe(router_stamps=True)`):
    the sample's Zenoh timestamp, in ns since the epoch. A router stamps each sample that comes without
    one (edgefleet's clients send none) as it takes it in, so on one host this splits a message's
    journey at the router. None when the sample carries no timestamp (no router on the way)."""

    key: str
    payload: bytes
    received_ns: int
    routed_ns: int | None = None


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

    def reliable_publisher(self, key: str, *, history: int) -> Publisher:
        """A publisher on `key` that keeps its last `history` samples for `subscribe_reliable`
        subscribers: a late joiner gets them as history, one that missed some gets them again. A put
        never blocks: what congestion or a dead link drops, the cache repairs (while it still holds it)."""
        ...

    def put(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, key_expr: str, inbox: Inbox[Received]) -> Handle: ...

    def subscribe_reliable(
        self, key_expr: str, inbox: Inbox[Received], *, history: bool = True, recovery: bool = True
    ) -> Handle:
        """Like `subscribe`, and for reliable publishers' samples also: with `history`, what their
        caches hold when this subscriber or a later publisher appears; with `recovery`, the samples it
        missed, fetched again from the caches. Per publisher, samples arrive in publication order and at
        most once; a new subscription (a restarted program) gets the history again, so de-duplicate by
        the message's own sequence number."""
        ...

    def fetch_history(self, key: str, inbox: Inbox[Received], *, newest: int) -> None:
        """Ask the caches of the reliable publishers on `key` for their newest `newest` samples again;
        they arrive in `inbox` (later: this returns at once), as Received on `key`. For repairs a
        `subscribe_reliable` subscriber did not make: de-duplicate by the message's sequence number."""
        ...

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


_Declared = (
    zenoh.Subscriber[None]
    | zenoh.LivelinessToken
    | zenoh.Queryable[None]
    | zenoh.Publisher
    | zenoh.ext.AdvancedPublisher
    | zenoh.ext.AdvancedSubscriber[None]
    | zenoh.ext.SampleMissListener[None]
)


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
    def __init__(self, pub: zenoh.Publisher | zenoh.ext.AdvancedPublisher) -> None:
        super().__init__(pub)
        self._pub = pub

    def put(self, payload: bytes) -> None:
        self._pub.put(payload)


class _ZenohReliableSubscriber(_ZenohHandle):
    """An AdvancedSubscriber and its sample-miss listener; `missed` counts samples it gave up on (a
    publisher's cache no longer held them)."""

    def __init__(self, sub: zenoh.ext.AdvancedSubscriber[None], key_expr: str) -> None:
        super().__init__(sub)
        self.missed = 0
        self._key_expr = key_expr
        self._listener = _ZenohHandle(sub.sample_miss_listener(self._on_miss))

    def _on_miss(self, miss: zenoh.ext.Miss) -> None:
        self.missed += miss.nb  # only this callback thread writes it
        log.warning("%s: %d sample(s) lost: no longer in the publisher's cache", self._key_expr, miss.nb)

    def close(self) -> None:
        self._listener.close()
        super().close()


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

    def reliable_publisher(self, key: str, *, history: int) -> Publisher:
        if history < 1:
            raise ValueError(f"history must be >= 1 sample, got {history}")
        pub = zenoh.ext.declare_advanced_publisher(
            self.session,
            key,
            congestion_control=zenoh.CongestionControl.DROP,  # the cache repairs what is dropped
            cache=zenoh.ext.CacheConfig(history),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(
                heartbeat=RELIABLE_HEARTBEAT_S, sporadic_heartbeat=None
            ),
            publisher_detection=True,  # subscribers that started first ask a late publisher for history
        )
        handle = _ZenohPublisher(pub)
        self._keep(handle)
        return handle

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def subscribe(self, key_expr: str, inbox: Inbox[Received], *, router_stamps: bool = False) -> Handle:
        """`router_stamps`: fill each Received's `routed_ns` from the sample's timestamp."""

        def on_sample(sample: zenoh.Sample) -> None:
            inbox.push(Received(str(sample.key_expr), _bytes(sample.payload), time.time_ns()))

        def on_stamped_sample(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            stamp = sample.timestamp
            routed_ns = None if stamp is None else stamp.get_time_as_ntp64().as_nanos()
            inbox.push(Received(str(sample.key_expr), _bytes(sample.payload), now, routed_ns))

        callback = on_stamped_sample if router_stamps else on_sample
        return self._keep(_ZenohHandle(self.session.declare_subscriber(key_expr, callback)))

    def subscribe_reliable(
        self, key_expr: str, inbox: Inbox[Received], *, history: bool = True, recovery: bool = True
    ) -> Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            inbox.push(Received(str(sample.key_expr), _bytes(sample.payload), time.time_ns()))

        sub = zenoh.ext.declare_advanced_subscriber(
            self.session,
            key_expr,
            on_sample,
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True) if history else None,
            recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True) if recovery else None,
        )
        return self._keep(_ZenohReliableSubscriber(sub, key_expr))

    def fetch_history(self, key: str, inbox: Inbox[Received], *, newest: int) -> None:
        if newest < 1:
            raise ValueError(f"newest must be >= 1 sample, got {newest}")

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                inbox.push(Received(str(reply.ok.key_expr), _bytes(reply.ok.payload), time.time_ns()))

        # the caches' queryables sit under the key (module docstring); they reply on the key itself
        self.session.get(
            f"{key}/@adv/pub/**?_max={newest}",
            on_reply,
            consolidation=zenoh.ConsolidationMode.NONE,
            accept_replies=zenoh.ReplyKeyExpr.ANY,
            timeout=FETCH_TIMEOUT_S,
        )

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


# The names Zenoh gives its runtime's threads: app(lication), acc(ept), tx, rx, net.
_NETWORK_THREAD = re.compile(r"(?:app|acc|tx|rx|net)-\d+")


def prioritize_network_threads(priority: int) -> int:
    """Put this process's Zenoh network threads under SCHED_FIFO at `priority` (1-99); returns how many
    it raised now (threads already at that priority are skipped; the threads a raised one starts
    inherit it).

    On a host whose cores are busy (a robot's control loop, the edge's planner) a thread that wakes for a
    message can wait tens of milliseconds for a core, and a message crosses several (the sender's tx,
    the router's rx and tx, the receiver's rx); docs/reliability.md has the runs with and without. They
    only move bytes and hand
    samples to callbacks that queue them, so they need little CPU; the kernel's real-time throttling
    (sched_rt_runtime_us) still keeps a share for everything else. Without the privilege
    (CAP_SYS_NICE) it logs a warning and leaves them as they are."""
    if not 1 <= priority <= 99:
        raise ValueError(f"network thread priority must be in [1, 99], got {priority}")
    raised = found = 0
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError as err:  # not Linux
        log.warning("cannot list this process's threads (%s): network threads keep their priority", err)
        return 0
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
            if not _NETWORK_THREAD.fullmatch(name):
                continue
            found += 1
            if (
                os.sched_getscheduler(tid) == os.SCHED_FIFO
                and os.sched_getparam(tid).sched_priority == priority
            ):
                continue  # raised by an earlier session of this process
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (FileNotFoundError, ProcessLookupError):  # the thread ended
            continue
        except PermissionError as err:
            log.warning(
                "cannot raise the Zenoh network threads to SCHED_FIFO %d (%s; needs CAP_SYS_NICE): they "
                "keep normal priority",
                priority,
                err,
            )
            return raised
        raised += 1
    if raised:
        log.info("%d Zenoh network threads at SCHED_FIFO priority %d", raised, priority)
    elif not found:
        log.warning("found no Zenoh network threads to raise (named %s)", _NETWORK_THREAD.pattern)
    return raised


def open_transport(conn: ConnectionConfig) -> ZenohTransport:
    """Open a Zenoh session as `conn` says (a `router` mode session is a real Zenoh router)."""
    transport = ZenohTransport(zenoh.open(conn.to_zenoh()))
    if conn.net_priority:
        prioritize_network_threads(conn.net_priority)
    return transport


GIL_SWITCH_INTERVAL_S = 0.001


def prompt_callbacks(interval_s: float = GIL_SWITCH_INTERVAL_S) -> None:
    """Shorten CPython's GIL switch interval (default 5 ms) for a process that receives over Zenoh.

    Zenoh hands every sample to a callback on one of its own threads, which needs the GIL. While the main
    thread computes (a robot process's control round, the edge's planner), a waiting callback gets the GIL
    only when the holder is asked to drop it, after the switch interval; and a loop that releases the GIL
    (a put, a wait) queues behind the computing thread again each time. At 1 ms, receipts are stamped and
    loop passes finish within about a millisecond of their turn instead of five."""
    sys.setswitchinterval(interval_s)


def init_logging() -> None:
    """Route Zenoh's own Rust logs to warnings only (its default is silent unless RUST_LOG is set)."""
    try:
        zenoh.init_log_from_env_or("warn")
    except Exception as err:  # already initialised in this process
        log.debug("zenoh logging: %s", err)


@functools.lru_cache(maxsize=1 << 16)
def key_matches(key_expr: str, key: str) -> bool:
    """Whether concrete `key` matches `key_expr` (Zenoh's `*` = one chunk, `**` = any number of chunks).
    Memoised: the in-memory bus asks the same (subscription, key) pairs on every delivery."""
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
    "RELIABLE_HEARTBEAT_S",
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
    "prompt_callbacks",
    "security_json5",
]
