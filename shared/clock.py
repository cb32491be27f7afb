"""Clock offset between a robot and the edge, estimated NTP-style from ping exchanges.

One exchange gives four stamps (integer ns): t0 the client sends, t1 the server receives, t2 the server
replies, t3 the client receives; t0 and t3 are on the client's clock, t1 and t2 on the server's. Then

    offset θ = ((t1 − t0) + (t2 − t3)) / 2     (server clock − client clock)
    round trip δ = (t3 − t0) − (t2 − t1)

and the true offset lies within θ ± δ/2 whatever the asymmetry of the two one-way delays. Queueing only
adds delay, so the exchange with the smallest round trip in a recent window gives the tightest bound
(the min-RTT filter). The wire format of the server's reply is here too; no transport code.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Final

import msgspec

DEFAULT_WINDOW: Final = 16
"""Exchanges kept by `ClockSync`: the estimate comes from the fastest of them."""
MAX_CLOCK_OFFSET_NS: Final = 86_400 * 1_000_000_000
"""Offsets beyond ±1 day are refused: clocks that far apart are misconfigured, not skewed."""


@dataclass(frozen=True)
class ClockSample:
    """One ping exchange: t0 client send, t1 server receive, t2 server reply, t3 client receive (ns)."""

    t0_ns: int
    t1_ns: int
    t2_ns: int
    t3_ns: int

    @property
    def rtt_ns(self) -> int:
        """Round trip on the wire: the client's wait minus the server's processing time."""
        return (self.t3_ns - self.t0_ns) - (self.t2_ns - self.t1_ns)

    @property
    def offset_ns(self) -> int:
        """θ = ((t1 − t0) + (t2 − t3)) / 2: server clock − client clock (rounded toward −∞)."""
        return ((self.t1_ns - self.t0_ns) + (self.t2_ns - self.t3_ns)) // 2


@dataclass(frozen=True)
class ClockEstimate:
    """The offset (server − client), the round trip of the exchange it came from, and the error bound:
    the true offset is within `offset_ns ± error_ns` (half that round trip)."""

    offset_ns: int
    rtt_ns: int
    error_ns: int
    samples: int


class ClockSync:
    """Keeps the newest `window` exchanges and estimates the offset from the one with the smallest RTT."""

    def __init__(self, window: int = DEFAULT_WINDOW) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self._samples: collections.deque[ClockSample] = collections.deque(maxlen=window)
        self.rejected = 0
        """Exchanges refused as impossible (negative round trip, server replying before receiving)."""

    def add(self, t0_ns: int, t1_ns: int, t2_ns: int, t3_ns: int) -> bool:
        """Add one exchange; returns False (and counts it) when its stamps cannot be right."""
        sample = ClockSample(int(t0_ns), int(t1_ns), int(t2_ns), int(t3_ns))
        if t3_ns < t0_ns or t2_ns < t1_ns or sample.rtt_ns < 0 or abs(sample.offset_ns) > MAX_CLOCK_OFFSET_NS:
            self.rejected += 1
            return False
        self._samples.append(sample)
        return True

    def __len__(self) -> int:
        return len(self._samples)

    def estimate(self) -> ClockEstimate | None:
        """The min-RTT estimate over the window, None before the first valid exchange."""
        if not self._samples:
            return None
        best = min(self._samples, key=lambda s: s.rtt_ns)
        return ClockEstimate(
            offset_ns=best.offset_ns,
            rtt_ns=best.rtt_ns,
            error_ns=math.ceil(best.rtt_ns / 2),
            samples=len(self._samples),
        )


class ClockReply(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The edge's answer to a clock query: when it received the query and when it replied (its clock)."""

    t1_ns: int
    t2_ns: int


_REPLY_ENCODER: Final = msgspec.msgpack.Encoder()
_REPLY_DECODER: Final = msgspec.msgpack.Decoder(ClockReply)
_MAX_REPLY_BYTES: Final = 64


def encode_clock_reply(t1_ns: int, t2_ns: int) -> bytes:
    """The MessagePack map {"t1_ns": int, "t2_ns": int} a plain-msgpack peer reads too."""
    return _REPLY_ENCODER.encode(ClockReply(t1_ns, t2_ns))


def decode_clock_reply(data: bytes) -> ClockReply:
    """Decode a clock reply strictly; raises ValueError for anything that is not one."""
    if len(data) > _MAX_REPLY_BYTES:
        raise ValueError(f"clock reply of {len(data)} bytes exceeds {_MAX_REPLY_BYTES}")
    try:
        reply = _REPLY_DECODER.decode(data)
    except msgspec.DecodeError as err:
        raise ValueError(f"not a clock reply: {err}") from None
    if reply.t1_ns < 0 or reply.t2_ns < reply.t1_ns:
        raise ValueError(f"clock reply stamps out of order: t1 {reply.t1_ns}, t2 {reply.t2_ns}")
    return reply


__all__ = [
    "DEFAULT_WINDOW",
    "MAX_CLOCK_OFFSET_NS",
    "ClockEstimate",
    "ClockReply",
    "ClockSample",
    "ClockSync",
    "decode_clock_reply",
    "encode_clock_reply",
]
