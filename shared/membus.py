"""An in-memory `Transport` for logic tests: many `MemoryTransport`s on one `MemoryBus`, delivering
synchronously into the same `Inbox` queues the Zenoh transport feeds. No network, no threads.

Reliable keys behave as zenoh-ext's do: a reliable publisher keeps its last `history` samples on the
bus, a new reliable subscriber gets them first (history), and `MemoryTransport.set_link(False)` cuts one
participant off (its puts fill its caches but reach nobody, it receives nothing) until
`set_link(True)`, when reliable subscribers with recovery get what they missed, in order, once
(liveliness tokens and queries do not see the cut). `fetch_history` answers from the caches at once.
"""

from __future__ import annotations

import collections
import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from shared.transport import Handle, Inbox, PresenceEvent, Publisher, QueryHandler, Received, key_matches


@dataclass
class _Cache:
    """A reliable publisher's last samples: (sample number, payload), numbers from 0 up."""

    cache_id: int
    key: str
    owner: MemoryTransport
    samples: collections.deque[tuple[int, bytes]]
    next_sn: int = 0


@dataclass
class _Sub:
    key_expr: str
    inbox: Inbox[Received]
    owner: MemoryTransport
    open: bool = True
    reliable: bool = False
    history: bool = False
    recovery: bool = False
    delivered: dict[int, int] = field(default_factory=dict)  # reliable: cache id -> last sample number


@dataclass
class _Watch:
    key_expr: str
    inbox: Inbox[PresenceEvent]
    open: bool = True


@dataclass
class _Queryable:
    key: str
    handler: QueryHandler
    open: bool = True


@dataclass
class MemoryBus:
    """The shared medium. `published` counts (key, payload bytes) of every put, for traffic assertions."""

    subs: list[_Sub] = field(default_factory=list)
    caches: list[_Cache] = field(default_factory=list)
    watches: list[_Watch] = field(default_factory=list)
    tokens: dict[int, str] = field(default_factory=dict)
    queryables: list[_Queryable] = field(default_factory=list)
    published: list[tuple[str, int]] = field(default_factory=list)
    lock: threading.RLock = field(default_factory=threading.RLock)
    _next_token: int = 0
    _cache_ids: itertools.count[int] = field(default_factory=itertools.count)

    def transport(self) -> MemoryTransport:
        return MemoryTransport(self)

    def deliver(self, key: str, payload: bytes, *, sender: MemoryTransport | None = None) -> None:
        with self.lock:
            self.published.append((key, len(payload)))
            if sender is not None and not sender.link_up:
                return
            now = time.time_ns()
            for s in self.subs:
                if s.open and s.owner.link_up and key_matches(s.key_expr, key):
                    s.inbox.push(Received(key, bytes(payload), now))

    def deliver_cached(self, cache: _Cache, payload: bytes) -> None:
        """A reliable publisher's put: cached, then sent to every subscriber its link reaches (a
        reliable one with recovery first gets what it missed of this cache)."""
        with self.lock:
            sn = cache.next_sn
            cache.next_sn += 1
            cache.samples.append((sn, bytes(payload)))
            self.published.append((cache.key, len(payload)))
            if not cache.owner.link_up:
                return
            now = time.time_ns()
            for s in self.subs:
                if not (s.open and s.owner.link_up and key_matches(s.key_expr, cache.key)):
                    continue
                first_contact = s.reliable and cache.cache_id not in s.delivered
                if first_contact and not s.history:
                    s.delivered[cache.cache_id] = sn - 1
                if s.reliable and (s.recovery or first_contact):
                    self._catch_up(s, cache)
                else:
                    s.inbox.push(Received(cache.key, bytes(payload), now))
                    s.delivered[cache.cache_id] = sn

    def _catch_up(self, sub: _Sub, cache: _Cache) -> None:
        """Push the samples of `cache` that `sub` has not had yet, in order."""
        last = sub.delivered.get(cache.cache_id, -1)
        now = time.time_ns()
        for sn, payload in cache.samples:
            if sn > last:
                sub.inbox.push(Received(cache.key, payload, now))
                last = sn
        sub.delivered[cache.cache_id] = last

    def recover(self) -> None:
        """Reliable subscribers catch up on the caches they can reach now: with recovery, on what they
        missed; with history, on caches they never heard from."""
        with self.lock:
            for s in self.subs:
                if not (s.open and s.reliable and s.owner.link_up):
                    continue
                for c in self.caches:
                    if not (c.owner.link_up and key_matches(s.key_expr, c.key)):
                        continue
                    known = c.cache_id in s.delivered
                    if (s.recovery and known) or (s.history and not known):
                        self._catch_up(s, c)

    def _presence(self, key: str, alive: bool) -> None:
        now = time.time_ns()
        for w in self.watches:
            if w.open and key_matches(w.key_expr, key):
                w.inbox.push(PresenceEvent(key, alive, now))


class _Closer:
    def __init__(self, close: Callable[[], None]) -> None:
        self._close = close
        self._done = False

    def close(self) -> None:
        if not self._done:
            self._done = True
            self._close()


class _MemPublisher:
    def __init__(self, transport: MemoryTransport, key: str) -> None:
        self._transport, self._key = transport, key

    def put(self, payload: bytes) -> None:
        self._transport.bus.deliver(self._key, payload, sender=self._transport)

    def close(self) -> None:
        return None


class _MemReliablePublisher:
    def __init__(self, bus: MemoryBus, cache: _Cache) -> None:
        self._bus, self._cache = bus, cache

    def put(self, payload: bytes) -> None:
        self._bus.deliver_cached(self._cache, payload)

    def close(self) -> None:
        with self._bus.lock:
            if self._cache in self._bus.caches:
                self._bus.caches.remove(self._cache)


class MemoryTransport:
    """One participant on a `MemoryBus`; closing it removes its tokens (peers see them disappear)."""

    def __init__(self, bus: MemoryBus) -> None:
        self.bus = bus
        self._handles: list[_Closer] = []
        self.closed = False
        self.link_up = True

    def set_link(self, up: bool) -> None:
        """Cut this participant off the bus (False) or reconnect it (True: reliable subscribers recover)."""
        with self.bus.lock:
            self.link_up = up
            if up:
                self.bus.recover()

    def _keep(self, closer: _Closer) -> Handle:
        self._handles.append(closer)
        return closer

    def publisher(self, key: str, *, droppable: bool = False) -> Publisher:
        return _MemPublisher(self, key)

    def reliable_publisher(self, key: str, *, history: int) -> Publisher:
        if history < 1:
            raise ValueError(f"history must be >= 1 sample, got {history}")
        with self.bus.lock:
            cache = _Cache(next(self.bus._cache_ids), key, self, collections.deque(maxlen=history))
            self.bus.caches.append(cache)
        pub = _MemReliablePublisher(self.bus, cache)
        self._keep(_Closer(pub.close))
        return pub

    def put(self, key: str, payload: bytes) -> None:
        self.bus.deliver(key, payload, sender=self)

    def subscribe(self, key_expr: str, inbox: Inbox[Received]) -> Handle:
        sub = _Sub(key_expr, inbox, self)
        with self.bus.lock:
            self.bus.subs.append(sub)

        def close() -> None:
            sub.open = False

        return self._keep(_Closer(close))

    def subscribe_reliable(
        self, key_expr: str, inbox: Inbox[Received], *, history: bool = True, recovery: bool = True
    ) -> Handle:
        sub = _Sub(key_expr, inbox, self, reliable=True, history=history, recovery=recovery)
        with self.bus.lock:
            for c in self.bus.caches:
                if not key_matches(key_expr, c.key):
                    continue
                if not history:
                    sub.delivered[c.cache_id] = c.next_sn - 1
                elif self.link_up and c.owner.link_up:
                    self.bus._catch_up(sub, c)
                # else: the history comes when the link does (`recover`)
            self.bus.subs.append(sub)

        def close() -> None:
            sub.open = False

        return self._keep(_Closer(close))

    def fetch_history(self, key: str, inbox: Inbox[Received], *, newest: int) -> None:
        if newest < 1:
            raise ValueError(f"newest must be >= 1 sample, got {newest}")
        with self.bus.lock:
            if not self.link_up:
                return
            now = time.time_ns()
            for c in self.bus.caches:
                if c.key == key and c.owner.link_up:
                    for _sn, payload in list(c.samples)[-newest:]:
                        inbox.push(Received(c.key, payload, now))

    def declare_token(self, key: str) -> Handle:
        with self.bus.lock:
            token_id = self.bus._next_token
            self.bus._next_token += 1
            self.bus.tokens[token_id] = key
            self.bus._presence(key, True)

        def close() -> None:
            with self.bus.lock:
                if self.bus.tokens.pop(token_id, None) is not None:
                    self.bus._presence(key, False)

        return self._keep(_Closer(close))

    def watch_presence(self, key_expr: str, inbox: Inbox[PresenceEvent]) -> Handle:
        watch = _Watch(key_expr, inbox)
        with self.bus.lock:
            now = time.time_ns()
            for key in self.bus.tokens.values():
                if key_matches(key_expr, key):
                    inbox.push(PresenceEvent(key, True, now))
            self.bus.watches.append(watch)

        def close() -> None:
            watch.open = False

        return self._keep(_Closer(close))

    def serve(self, key: str, handler: QueryHandler) -> Handle:
        q = _Queryable(key, handler)
        with self.bus.lock:
            self.bus.queryables.append(q)

        def close() -> None:
            q.open = False

        return self._keep(_Closer(close))

    def query(self, selector: str, payload: bytes = b"", *, timeout_s: float = 1.0) -> list[Received]:
        key_expr = selector.split("?", 1)[0]
        out: list[Received] = []
        with self.bus.lock:
            targets = [q for q in self.bus.queryables if q.open and key_matches(key_expr, q.key)]
        for q in targets:
            reply = q.handler(q.key, payload)
            if reply is not None:
                out.append(Received(q.key, reply, time.time_ns()))
        return out

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()


__all__ = ["MemoryBus", "MemoryTransport"]
