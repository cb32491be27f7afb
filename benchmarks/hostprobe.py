"""How promptly this host wakes a sleeping thread: a probe for the benchmarks that load the machine.

A thread sleeps `period_s` over and over and counts how much later than asked it woke up. On an idle
host the delay stays well under a millisecond. Under load it shows what every waiting thread of the
measured processes meets on its way (a Zenoh network thread with a pose to send, a router thread, the
edge's receiving thread): a pose's age is a chain of such wake-ups. The probe costs a few hundredths
of a millisecond per wake-up, 200 times a second by default.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from edge_server.metrics import Histogram, counts_between

STALL_S = 0.030  # a wake-up this late counts as a stall


class WakeProbe:
    """Runs from construction until `close()`; `snapshot()` marks a window's start, `report(mark)` its
    figures since then."""

    def __init__(self, period_s: float = 0.005) -> None:
        if not 0.0 < period_s <= 1.0:
            raise ValueError(f"period_s must be in (0, 1], got {period_s}")
        self.period_s = period_s
        self.delays = Histogram(bin_s=0.0005, max_s=10.0)
        self.max_s = 0.0
        self._stalls = 0
        self._wake_ups = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wake-probe", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            self._sleep()
            late_s = time.monotonic() - t0 - self.period_s
            with self._lock:
                self.delays.add(late_s)
                self.max_s = max(self.max_s, late_s)
                self._stalls += late_s >= STALL_S
                self._wake_ups += 1

    def _sleep(self) -> None:
        time.sleep(self.period_s)

    def snapshot(self) -> tuple[list[list[int]], int, int, float]:
        """A mark to measure a window from: (histogram counts, stalls and wake-ups so far, its monotonic
        time). The maximum restarts here."""
        with self._lock:
            self.max_s = 0.0
            return self.delays.counts(), self._stalls, self._wake_ups, time.monotonic()

    def report(self, mark: tuple[list[list[int]], int, int, float]) -> dict[str, Any]:
        """The window since `mark`: wake-ups, their delay p50/p99/p99.9 and max (ms), and stalls (≥ 30
        ms late) per minute."""
        counts0, stalls0, ups0, t0 = mark
        with self._lock:
            counts = counts_between(counts0, self.delays.counts())
            stalls = self._stalls - stalls0
            ups = self._wake_ups - ups0
            max_s = self.max_s
        minutes = max(1e-9, (time.monotonic() - t0) / 60.0)

        def ms(p: float) -> float | None:
            v = Histogram.percentile_of(counts, p, self.delays.bin_s)
            return None if v is None else 1e3 * v

        return {
            "wake_ups": ups,
            "wake_delay_p50_ms": ms(50),
            "wake_delay_p99_ms": ms(99),
            "wake_delay_p999_ms": ms(99.9),
            "wake_delay_max_ms": 1e3 * max_s,
            "wake_stalls_per_min": stalls / minutes,
        }

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
