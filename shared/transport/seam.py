"""The transport seam: what edgefleet programs need from the network, in plain bytes.

A program publishes, subscribes into an `Inbox` (a bounded queue the program drains in its own loop, so
no project code ever runs inside a network callback), declares and watches liveliness tokens, and serves
and sends queries. `shared.transport.zenoh_session` implements `Transport` over Zenoh, `shared.membus`
in memory, so planning, fusion and control are tested without a network. Nothing here imports Zenoh.
"""

from __future__ import annotations

import collections
import functools
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

SIGHTINGS_HISTORY = 256  # sightings a robot keeps for the edge (robot_agent AgentConfig.sightings_history)

T = TypeVar("T")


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
    "SIGHTINGS_HISTORY",
    "Handle",
    "Inbox",
    "PresenceEvent",
    "Publisher",
    "QueryHandler",
    "Received",
    "Transport",
    "key_matches",
]
