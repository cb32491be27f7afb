"""The link emulator's per-connection parts: the token bucket that paces a direction, the record of one
proxied connection, and the reset that drops a TCP end with RST."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
from dataclasses import dataclass, field
from typing import Any


class TokenBucket:
    """Reservation form: `reserve` says when n bytes will have been sent (it may run into debt)."""

    def __init__(self, rate_bytes_per_s: float, now_s: float) -> None:
        self.rate_bytes_per_s = rate_bytes_per_s
        self.burst_bytes = max(1500.0, rate_bytes_per_s * 0.005)
        self._tokens = self.burst_bytes
        self._t_s = now_s

    def reserve(self, n_bytes: int, now_s: float) -> float:
        self._tokens = min(self.burst_bytes, self._tokens + (now_s - self._t_s) * self.rate_bytes_per_s)
        self._t_s = now_s
        self._tokens -= n_bytes
        return now_s if self._tokens >= 0 else now_s - self._tokens / self.rate_bytes_per_s


@dataclass
class Connection:
    """One proxied connection: its two transports, its forwarding tasks and the bytes delivered each way."""

    conn_id: int
    peer: str
    bytes_up: int = 0
    bytes_down: int = 0
    open: bool = True
    transports: list[asyncio.BaseTransport] = field(default_factory=list)
    tasks: list[asyncio.Task[None]] = field(default_factory=list)

    def snapshot(self) -> dict[str, Any]:
        return dict(
            id=self.conn_id,
            peer=self.peer,
            bytes_up=self.bytes_up,
            bytes_down=self.bytes_down,
            open=self.open,
        )

    def reset(self) -> None:
        """Drop both ends with RST (SO_LINGER 0) and stop forwarding; queued bytes are lost."""
        for task in self.tasks:
            task.cancel()
        for transport in self.transports:
            abort_with_rst(transport)


def abort_with_rst(transport: asyncio.BaseTransport) -> None:
    """Close `transport` so that its peer sees a reset (SO_LINGER 0), not an orderly end of stream."""
    sock = transport.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    if isinstance(transport, asyncio.WriteTransport):
        transport.abort()
    else:
        transport.close()
