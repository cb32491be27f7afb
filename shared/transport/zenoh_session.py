"""`ZenohTransport`: the `Transport` seam (shared.transport.seam) over one Zenoh session.

Every sample reaches the program through an `Inbox`: the Zenoh callbacks here only queue, no project
code runs on a Zenoh thread.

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

import logging
import threading
import time
from dataclasses import dataclass, field

import zenoh
import zenoh.ext

from shared.host import prioritize_network_threads
from shared.transport.seam import Handle, Inbox, PresenceEvent, Publisher, QueryHandler, Received
from shared.transport.zenoh_config import ConnectionConfig

log = logging.getLogger(__name__)

FETCH_TIMEOUT_S = 2.0  # a `fetch_history` query's: the replies that come later are not waited for
RELIABLE_HEARTBEAT_S = 0.5  # how soon a subscriber learns it missed a reliable publisher's last sample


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


def open_transport(conn: ConnectionConfig) -> ZenohTransport:
    """Open a Zenoh session as `conn` says (a `router` mode session is a real Zenoh router)."""
    transport = ZenohTransport(zenoh.open(conn.to_zenoh()))
    if conn.net_priority:
        prioritize_network_threads(conn.net_priority)
    return transport


def init_logging() -> None:
    """Route Zenoh's own Rust logs to warnings only (its default is silent unless RUST_LOG is set)."""
    try:
        zenoh.init_log_from_env_or("warn")
    except Exception as err:  # already initialised in this process
        log.debug("zenoh logging: %s", err)


__all__ = ["FETCH_TIMEOUT_S", "RELIABLE_HEARTBEAT_S", "ZenohTransport", "init_logging", "open_transport"]
