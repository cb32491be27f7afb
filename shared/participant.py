"""What every program on the fleet network keeps for itself: the things it declared on its transport
(closed together) and the log of payloads it rejected (counted by reason, each cause logged once)."""

from __future__ import annotations

import collections
import logging

from shared.codec import DecodeError
from shared.transport import Handle, Publisher


class Declarations:
    """Subscribers, tokens, queryables and publishers one program declared, undeclared together (newest
    first) by `close()`; idempotent, and the transport itself stays open."""

    def __init__(self) -> None:
        self.handles: list[Handle] = []
        self.publishers: list[Publisher] = []
        self.closed = False

    def keep(self, handle: Handle) -> Handle:
        self.handles.append(handle)
        return handle

    def keep_publisher(self, pub: Publisher) -> Publisher:
        self.publishers.append(pub)
        return pub

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for handle in reversed(self.handles):
            handle.close()
        for pub in self.publishers:
            pub.close()
        self.handles.clear()
        self.publishers.clear()


class RejectLog:
    """Rejected payloads of one receiver: `counts` by reason; each (topic, reason) cause is logged once,
    as a warning on `logger` with `prefix` (e.g. the robot id) in front."""

    def __init__(self, logger: logging.Logger, *, prefix: str = "") -> None:
        self.counts: collections.Counter[str] = collections.Counter()
        self._logger = logger
        self._prefix = f"{prefix}: " if prefix else ""
        self._logged: set[tuple[str, str]] = set()

    def add(self, key: str, err: DecodeError) -> None:
        self.counts[err.reason] += 1
        topic = key.rsplit("/", 1)[-1]
        if (topic, err.reason) not in self._logged:
            self._logged.add((topic, err.reason))
            self._logger.warning("%sdropped a bad payload on %s (%s): %s", self._prefix, key, err.reason, err)


__all__ = ["Declarations", "RejectLog"]
