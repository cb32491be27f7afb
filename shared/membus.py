"""An in-memory `Transport` for logic tests: many `MemoryTransport`s on one `MemoryBus`, delivering
synchronously into the same `Inbox` queues the Zenoh transport feeds. No network, no threads.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from shared.transport import Handle, Inbox, PresenceEvent, Publisher, QueryHandler, Received, key_matches


@dataclass
class _Sub:
    key_expr: str
    inbox: Inbox[Received]
    open: bool = True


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
    watches: list[_Watch] = field(default_factory=list)
    tokens: dict[int, str] = field(default_factory=dict)
    queryables: list[_Queryable] = field(default_factory=list)
    published: list[tuple[str, int]] = field(default_factory=list)
    lock: threading.RLock = field(default_factory=threading.RLock)
    _next_token: int = 0

    def transport(self) -> MemoryTransport:
        return MemoryTransport(self)

    def deliver(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.published.append((key, len(payload)))
            now = time.time_ns()
            for s in self.subs:
                if s.open and key_matches(s.key_expr, key):
                    s.inbox.push(Received(key, bytes(payload), now))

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
    def __init__(self, bus: MemoryBus, key: str) -> None:
        self._bus, self._key = bus, key

    def put(self, payload: bytes) -> None:
        self._bus.deliver(self._key, payload)

    def close(self) -> None:
        return None


class MemoryTransport:
    """One participant on a `MemoryBus`; closing it removes its tokens (peers see them disappear)."""

    def __init__(self, bus: MemoryBus) -> None:
        self.bus = bus
        self._handles: list[_Closer] = []
        self.closed = False

    def _keep(self, closer: _Closer) -> Handle:
        self._handles.append(closer)
        return closer

    def publisher(self, key: str, *, droppable: bool = False) -> Publisher:
        return _MemPublisher(self.bus, key)

    def put(self, key: str, payload: bytes) -> None:
        self.bus.deliver(key, payload)

    def subscribe(self, key_expr: str, inbox: Inbox[Received]) -> Handle:
        sub = _Sub(key_expr, inbox)
        with self.bus.lock:
            self.bus.subs.append(sub)

        def close() -> None:
            sub.open = False

        return self._keep(_Closer(close))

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
