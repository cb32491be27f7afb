"""`ClockPinger`: a robot process's estimate of the edge's clock, from pings to the edge's clock queryable.

Each robot reports the estimate and puts the edge's route stamps on its own clock with it
(`RobotAgent.set_clock`); the estimate itself is shared.clock's min-RTT filter. A query blocks, so the
pings run in a thread of their own, never in the control loop.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from shared.clock import ClockSync, decode_clock_reply

if TYPE_CHECKING:
    from shared.transport import Transport

log = logging.getLogger(__name__)

CLOCK_PERIOD_S = 2.0  # one burst of clock pings to the edge this often, per process


class ClockPinger:
    """Pings the edge's clock queryable from a background thread (a query blocks: never in the control
    loop), `burst` pings every `period_s`, and hands each new min-RTT estimate (shared.clock) to
    `on_estimate(offset_ns, rtt_ns)`: edge clock − this host's clock."""

    def __init__(
        self,
        transport: Transport,
        key: str,
        on_estimate: Callable[[int, int], None],
        *,
        period_s: float = CLOCK_PERIOD_S,
        burst: int = 3,
        timeout_s: float = 1.0,
    ) -> None:
        self.transport = transport
        self.key = key
        self.on_estimate = on_estimate
        self.period_s = period_s
        self.burst = burst
        self.timeout_s = timeout_s
        self.sync = ClockSync()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="clock-ping", daemon=True)
        self._logged = False

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=self.timeout_s + 2.0)

    @property
    def running(self) -> bool:
        """Whether the background thread is pinging: from `start` until `stop` has joined it."""
        return self._thread.is_alive()

    def ping(self) -> bool:
        """One exchange; whether it gave a valid sample."""
        t0_ns = time.time_ns()
        try:
            replies = self.transport.query(self.key, timeout_s=self.timeout_s)
        except Exception as err:  # zenoh's own errors (session closing, no route): try again later
            log.debug("clock ping failed: %s", err)
            return False
        for reply in replies[:1]:
            try:
                r = decode_clock_reply(reply.payload)
            except ValueError as err:
                if not self._logged:
                    self._logged = True
                    log.warning("bad clock reply on %s: %s", self.key, err)
                return False
            return self.sync.add(t0_ns, r.t1_ns, r.t2_ns, reply.received_ns)
        return False

    def _run(self) -> None:
        while not self._stop.is_set():
            got = [self.ping() for _ in range(self.burst) if not self._stop.is_set()]
            estimate = self.sync.estimate()
            if any(got) and estimate is not None:
                self.on_estimate(estimate.offset_ns, estimate.rtt_ns)
                log.debug("clock: offset %d ns, rtt %d ns", estimate.offset_ns, estimate.rtt_ns)
            self._stop.wait(self.period_s)


__all__ = ["CLOCK_PERIOD_S", "ClockPinger"]
