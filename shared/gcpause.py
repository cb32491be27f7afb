"""Garbage-collector pauses in the long-running processes (edge, robots, router, measure).

A full CPython collection (generation 2) walks every tracked object while it holds the interpreter
lock, so it stops every Python thread of the process. After start-up the heap holds the imported
libraries (torch, numpy, zenoh, scikit-fuzzy) and the loaded maps: objects that live as long as the
process. In the edge with 20 robots a full collection took 96-154 ms (three of them in a 60 s run,
one mid-run), long enough to push a sighting-to-route latency past its 100 ms target on its own.

`freeze_startup_heap()` collects once and moves what survives to the permanent generation
(`gc.freeze`), so later collections walk only what was made since. `watch_pauses()` logs every
collection longer than a threshold, which is how such pauses are found again.
"""

from __future__ import annotations

import gc
import logging
import time
from typing import Any

log = logging.getLogger(__name__)


def freeze_startup_heap() -> int:
    """Collect, then exempt every surviving object from later collections; returns how many were frozen.
    Call it once the process is set up (imports done, maps loaded), before it starts serving."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class PauseWatch:
    """A `gc.callbacks` hook: counts collections and keeps the longest pause; logs those over
    `log_over_s` (DEBUG). `close()` unhooks it."""

    def __init__(self, log_over_s: float = 0.02) -> None:
        self.log_over_s = log_over_s
        self.collections = 0
        self.max_pause_s = 0.0
        self._t0 = 0.0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        pause = time.perf_counter() - self._t0
        self.collections += 1
        self.max_pause_s = max(self.max_pause_s, pause)
        if pause > self.log_over_s:
            log.debug(
                "gc generation %d paused the process %.1f ms (%d collected)",
                info.get("generation", -1),
                1e3 * pause,
                info.get("collected", 0),
            )

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)


def watch_pauses(log_over_s: float = 0.02) -> PauseWatch:
    """Start a `PauseWatch` (see there)."""
    return PauseWatch(log_over_s)


__all__ = ["PauseWatch", "freeze_startup_heap", "watch_pauses"]
