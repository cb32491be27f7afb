"""Where a loop pass's time goes: the stages of the slowest pass in each reporting window.

A sighting or a goal that arrives while the loop is in a pass waits for the rest of it, so a slow pass
is the tail of every latency the edge answers. `PassTimer` times each pass by stage (`start`, `mark`
after each stage, `finish`) at the cost of one clock read per stage, keeps the slowest pass of the
window and, once a window of `window_s` is over, logs it with how many passes took longer than
`slow_s`, if any did.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

log = logging.getLogger(__name__)


class PassTimer:
    """The stages of the slowest loop pass per window (the module docstring)."""

    def __init__(
        self,
        *,
        slow_s: float = 0.03,
        window_s: float = 10.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not slow_s > 0 or not window_s > 0:
            raise ValueError(f"slow_s and window_s must be positive, got {slow_s} and {window_s}")
        self.slow_s = slow_s
        self.window_s = window_s
        self._clock = clock
        self._t0 = self._last = 0.0
        self._stages: list[tuple[str, float]] = []
        self._window_start: float | None = None
        self.slowest: tuple[float, list[tuple[str, float]]] | None = None
        """(seconds, [(stage, seconds), ...]) of the slowest pass of the window so far."""
        self.slow_passes = 0
        """Passes of the window so far that took longer than `slow_s`."""

    def start(self) -> None:
        """A pass begins."""
        self._t0 = self._last = self._clock()
        self._stages = []
        if self._window_start is None:
            self._window_start = self._t0

    def mark(self, stage: str) -> None:
        """`stage` has just ended: its time is the time since the last mark (or the start)."""
        now = self._clock()
        self._stages.append((stage, now - self._last))
        self._last = now

    def finish(self) -> str | None:
        """The pass is over; returns the line logged when this pass closed a window with a slow pass."""
        now = self._clock()
        took = now - self._t0
        if took > self.slow_s:
            self.slow_passes += 1
        if self.slowest is None or took > self.slowest[0]:
            self.slowest = (took, self._stages)
        if self._window_start is None or now - self._window_start < self.window_s:
            return None
        line = None
        if self.slow_passes and self.slowest is not None:
            total, stages = self.slowest
            parts = ", ".join(f"{name} {1e3 * s:.1f}" for name, s in stages if s >= 0.0005)
            line = (
                f"slowest loop pass of the last {now - self._window_start:.0f} s: {1e3 * total:.1f} ms "
                f"({parts or 'no stage over 0.5 ms'}); {self.slow_passes} pass(es) over "
                f"{1e3 * self.slow_s:.0f} ms"
            )
            log.info("%s", line)
        self._window_start, self.slowest, self.slow_passes = now, None, 0
        return line


__all__ = ["PassTimer"]
