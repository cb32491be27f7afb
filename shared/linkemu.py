"""A TCP proxy that emulates a factory Wi-Fi link between a robot and the Zenoh router.

The kernel here has no netem, so robots connect through a `LinkEmulator`, which adds one-way delay and
jitter, limits bandwidth, cuts the link, and counts the bytes it carries each way (the true bytes on the
wire, which the Zenoh Python wheel cannot report).

Model, per direction (uplink = client→upstream, downlink = upstream→client): a chunk read at time t is
serialised by a token bucket shared by all connections of that direction (done at t_tx ≥ t), then
released at t_tx + delay + jitter, never before the previous chunk of its connection (jitter never
reorders bytes). Chunks are timestamped on receipt and released by a separate writer task, so delay does
not cut throughput.

Cut semantics: while the link is down, every open connection is reset (RST to both ends, buffered bytes
dropped) and each new connection is accepted and reset at once, as a Wi-Fi drop that kills TCP would.
When the cut ends new connections pass again: a Zenoh client re-connects by itself, so its lease and
reconnect logic is exercised. Overlapping cuts merge. Everything random draws from `LinkProfile.seed`.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import random
import threading
import time
from typing import Any, Literal, TypeAlias

from shared.linkconn import Connection, TokenBucket, abort_with_rst
from shared.linkprofile import LinkProfile

log = logging.getLogger(__name__)

Address = tuple[str, int]
Direction = Literal["up", "down"]
_MAX_READ_BYTES = 65536
_QUEUE_CHUNKS = 1024  # per direction and connection; a full queue stops reading (TCP backpressure)
_CONNECT_TIMEOUT_S = 5.0
_Queue: TypeAlias = "asyncio.Queue[tuple[float, bytes]]"  # (release time, chunk); b"" ends the stream


class LinkEmulator:
    """The proxy: listens on `listen`, forwards each connection to `upstream` through the `profile`.

    It runs its own asyncio loop in a daemon thread. `start()` returns the bound port; `stop()` resets
    every connection and joins the thread. `stats()` and `cut()` may be called from any thread.
    """

    def __init__(
        self,
        listen: Address = ("127.0.0.1", 0),
        upstream: Address = ("127.0.0.1", 7447),
        profile: LinkProfile | None = None,
    ) -> None:
        self.listen = listen
        self.upstream = upstream
        self.profile = profile if profile is not None else LinkProfile()
        self._lock = threading.Lock()  # guards the counters below, read by stats()
        self._connections: dict[int, Connection] = {}
        self._refused = 0
        self._cuts_started = 0
        self._cuts_done = 0
        self._link_up = True
        self._down_until_s = 0.0
        self._t0_s = 0.0
        self._ids = itertools.count(1)
        self._port: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop_event: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._buckets: dict[Direction, TokenBucket] = {}

    # --- control, from any thread ------------------------------------------------------------------

    def start(self, *, timeout_s: float = 5.0) -> int:
        """Start listening; the bound port (raises OSError if it cannot bind)."""
        if self._thread is not None:
            raise RuntimeError("LinkEmulator already started")
        self._thread = threading.Thread(target=self._run_thread, name="linkemu", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError("link emulator did not start")
        if self._error is not None:
            self._thread.join(timeout_s)
            raise self._error
        assert self._port is not None
        return self._port

    @property
    def port(self) -> int:
        if self._port is None:
            raise RuntimeError("LinkEmulator not started")
        return self._port

    def stop(self, *, timeout_s: float = 5.0) -> None:
        """Close the listener and reset every connection; idempotent."""
        loop, stop_event, thread = self._loop, self._stop_event, self._thread
        if loop is not None and stop_event is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed between the check and the call
                loop.call_soon_threadsafe(stop_event.set)
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                log.warning("link emulator thread did not stop within %.1f s", timeout_s)

    def cut(self, duration_s: float, *, timeout_s: float = 5.0) -> None:
        """Take the link down now for `duration_s`; when this returns, open connections are reset."""
        if self._loop is None:
            raise RuntimeError("LinkEmulator not started")
        future = asyncio.run_coroutine_threadsafe(self._cut_now(duration_s), self._loop)
        future.result(timeout_s)

    def stats(self) -> dict[str, Any]:
        """Counters so far: bytes_up/bytes_down (delivered, all connections), connections (accepted and
        forwarded), connections_open, connections_refused (reset during a cut), cuts_started,
        cuts_done (ended), link_up, uptime_s, and per_connection [{id, peer, bytes_up, bytes_down, open}]."""
        with self._lock:
            conns = list(self._connections.values())
            per = [c.snapshot() for c in conns]
            return {
                "bytes_up": sum(c.bytes_up for c in conns),
                "bytes_down": sum(c.bytes_down for c in conns),
                "connections": len(conns),
                "connections_open": sum(c.open for c in conns),
                "connections_refused": self._refused,
                "cuts_started": self._cuts_started,
                "cuts_done": self._cuts_done,
                "link_up": self._link_up,
                "uptime_s": time.monotonic() - self._t0_s if self._port is not None else 0.0,
                "per_connection": per,
            }

    def __enter__(self) -> LinkEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- the loop thread ---------------------------------------------------------------------------

    def _run_thread(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as err:  # reported to start(), or logged if it happens later
            if not self._ready.is_set():
                self._error = err
            else:
                log.exception("link emulator failed")
        finally:
            self._ready.set()

    async def _main(self) -> None:
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._stop_event = asyncio.Event()
        self._t0_s = loop.time()
        if self.profile.bandwidth_kbps is not None:
            rate = self.profile.bandwidth_kbps * 1000.0 / 8.0
            self._buckets = {"up": TokenBucket(rate, self._t0_s), "down": TokenBucket(rate, self._t0_s)}
        server = await asyncio.start_server(self._on_client, self.listen[0], self.listen[1])
        self._port = int(server.sockets[0].getsockname()[1])
        log.info(
            "link emulator on %s:%d -> %s:%d, %s", self.listen[0], self._port, *self.upstream, self.profile
        )
        scheduler = asyncio.create_task(self._run_cut_schedule())
        self._ready.set()
        try:
            await self._stop_event.wait()
        finally:
            scheduler.cancel()
            server.close()
            with self._lock:
                conns = [c for c in self._connections.values() if c.open]
            tasks = [t for c in conns for t in c.tasks]
            for c in conns:
                c.reset()
            await asyncio.gather(*tasks, scheduler, return_exceptions=True)
            await server.wait_closed()

    async def _run_cut_schedule(self) -> None:
        loop = asyncio.get_running_loop()
        for start_s, duration_s in self.profile.iter_cuts():
            await asyncio.sleep(max(0.0, self._t0_s + start_s - loop.time()))
            await self._cut_now(duration_s)

    async def _cut_now(self, duration_s: float) -> None:
        loop = asyncio.get_running_loop()
        end_s = loop.time() + duration_s
        with self._lock:
            self._cuts_started += 1
            self._link_up = False
            self._down_until_s = max(self._down_until_s, end_s)
            victims = [c for c in self._connections.values() if c.open]
        log.info("link cut for %.2f s: resetting %d connection(s)", duration_s, len(victims))
        for c in victims:
            c.reset()
        loop.call_at(end_s, self._end_cut)

    def _end_cut(self) -> None:
        assert self._loop is not None
        with self._lock:
            self._cuts_done += 1
            if self._loop.time() >= self._down_until_s:
                self._link_up = True
                log.info("link up again")

    async def _on_client(self, client_r: asyncio.StreamReader, client_w: asyncio.StreamWriter) -> None:
        host, port = client_w.get_extra_info("peername")[:2]
        peer = f"{host}:{port}"
        with self._lock:
            link_up = self._link_up
            if not link_up:
                self._refused += 1
        if not link_up:
            log.debug("link down: resetting new connection from %s", peer)
            abort_with_rst(client_w.transport)
            return
        try:
            up_r, up_w = await asyncio.wait_for(asyncio.open_connection(*self.upstream), _CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as err:
            log.warning("cannot reach upstream %s:%d for %s: %s", *self.upstream, peer, err)
            abort_with_rst(client_w.transport)
            return
        except asyncio.CancelledError:  # stopped while connecting
            abort_with_rst(client_w.transport)
            raise
        conn = Connection(next(self._ids), peer, transports=[client_w.transport, up_w.transport])
        with self._lock:
            self._connections[conn.conn_id] = conn
            link_up = self._link_up  # a cut may have begun while connecting
        if not link_up:
            conn.reset()
        else:
            await self._forward(conn, client_r, client_w, up_r, up_w)
        with self._lock:
            conn.open = False

    async def _forward(
        self,
        conn: Connection,
        client_r: asyncio.StreamReader,
        client_w: asyncio.StreamWriter,
        up_r: asyncio.StreamReader,
        up_w: asyncio.StreamWriter,
    ) -> None:
        up_q: _Queue = asyncio.Queue(_QUEUE_CHUNKS)
        down_q: _Queue = asyncio.Queue(_QUEUE_CHUNKS)
        conn.tasks = [
            asyncio.create_task(self._read(conn, "up", client_r, up_q)),
            asyncio.create_task(self._write(conn, "up", up_w, up_q)),
            asyncio.create_task(self._read(conn, "down", up_r, down_q)),
            asyncio.create_task(self._write(conn, "down", client_w, down_q)),
        ]
        _, pending = await asyncio.wait(conn.tasks, return_when=asyncio.FIRST_EXCEPTION)
        if pending:  # an end failed (reset, broken pipe) or a cut cancelled us: drop the whole connection
            conn.reset()
            await asyncio.gather(*pending, return_exceptions=True)
        else:
            for w in (client_w, up_w):
                w.close()
        for t in conn.tasks:
            if not t.cancelled() and t.exception() is not None:
                log.debug("connection %d (%s) ended: %r", conn.conn_id, conn.peer, t.exception())

    async def _read(
        self, conn: Connection, direction: Direction, reader: asyncio.StreamReader, queue: _Queue
    ) -> None:
        """Timestamp each chunk on receipt with its release time; an empty chunk is the end of stream."""
        loop = asyncio.get_running_loop()
        rng = random.Random(f"jitter:{self.profile.seed}:{conn.conn_id}:{direction}")
        bucket = self._buckets.get(direction)
        read_bytes = _MAX_READ_BYTES
        if bucket is not None:  # ~10 ms of transmission per chunk, so pacing is smooth
            read_bytes = int(min(_MAX_READ_BYTES, max(1024.0, bucket.rate_bytes_per_s * 0.01)))
        delay_s, jitter_s = self.profile.delay_ms / 1000.0, self.profile.jitter_ms / 1000.0
        last_release_s = 0.0
        while True:
            data = await reader.read(read_bytes)
            now_s = loop.time()
            sent_s = bucket.reserve(len(data), now_s) if bucket is not None and data else now_s
            extra_s = delay_s
            if jitter_s > 0:
                if self.profile.jitter_distribution == "normal":
                    extra_s += rng.gauss(0.0, jitter_s)
                else:
                    extra_s += rng.uniform(-jitter_s, jitter_s)
            last_release_s = max(last_release_s, sent_s + max(0.0, extra_s))
            await queue.put((last_release_s, data))
            if not data:
                return

    async def _write(
        self, conn: Connection, direction: Direction, writer: asyncio.StreamWriter, queue: _Queue
    ) -> None:
        """Deliver each chunk at its release time and count it; half-close at end of stream."""
        loop = asyncio.get_running_loop()
        while True:
            release_s, data = await queue.get()
            wait_s = release_s - loop.time()
            if wait_s > 0:
                await asyncio.sleep(wait_s)
            if not data:
                if writer.can_write_eof():
                    writer.write_eof()
                return
            # counted before the write: the peer may act on the bytes (and a reader of `stats` see that)
            # before this thread runs again
            with self._lock:
                if direction == "up":
                    conn.bytes_up += len(data)
                else:
                    conn.bytes_down += len(data)
            writer.write(data)
            await writer.drain()


__all__ = ["Address", "LinkEmulator", "LinkProfile"]
