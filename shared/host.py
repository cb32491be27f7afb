"""How a long-running edgefleet process tunes its host: the Zenoh network threads' priority, the GIL
switch interval, the garbage collector's pauses, and its stop signals.

None of it changes what a process computes, only when: on a busy host (a robot's control loop, the edge's
planner) a message waits for a core, a callback for the GIL, a loop for a full collection. Each helper
here takes one of those waits away, and each command calls the ones it needs once it is set up.

Garbage collection: a full CPython collection (generation 2) walks every tracked object while it holds
the interpreter lock, so it stops every Python thread of the process. After start-up the heap holds the
imported libraries (torch, numpy, zenoh, scikit-fuzzy) and the loaded maps: objects that live as long as
the process. In the edge with 20 robots a full collection took 96-154 ms (three of them in a 60 s run,
one mid-run), long enough to push a sighting-to-route latency past its 100 ms target on its own.
`freeze_startup_heap()` collects once and moves what survives to the permanent generation
(`gc.freeze`), so later collections walk only what was made since. `watch_pauses()` logs every
collection longer than a threshold, which is how such pauses are found again.
"""

from __future__ import annotations

import gc
import logging
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

log = logging.getLogger(__name__)

GIL_SWITCH_INTERVAL_S = 0.001

# The names Zenoh gives its runtime's threads: app(lication), acc(ept), tx, rx, net.
_NETWORK_THREAD = re.compile(r"(?:app|acc|tx|rx|net)-\d+")


def prioritize_network_threads(priority: int) -> int:
    """Put this process's Zenoh network threads under SCHED_FIFO at `priority` (1-99); returns how many
    it raised now (threads already at that priority are skipped; the threads a raised one starts
    inherit it).

    On a host whose cores are busy (a robot's control loop, the edge's planner) a thread that wakes for a
    message can wait tens of milliseconds for a core, and a message crosses several (the sender's tx,
    the router's rx and tx, the receiver's rx); docs/benchmarks/fleet-notes.md has the load test run with
    them raised. They only move bytes and hand samples to callbacks that queue them, so they need little
    CPU; the kernel's real-time throttling (sched_rt_runtime_us) still keeps a share for everything else.
    Without the privilege (CAP_SYS_NICE) it logs a warning and leaves them as they are."""
    if not 1 <= priority <= 99:
        raise ValueError(f"network thread priority must be in [1, 99], got {priority}")
    raised = found = 0
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError as err:  # not Linux
        log.warning("cannot list this process's threads (%s): network threads keep their priority", err)
        return 0
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
            if not _NETWORK_THREAD.fullmatch(name):
                continue
            found += 1
            if (
                os.sched_getscheduler(tid) == os.SCHED_FIFO
                and os.sched_getparam(tid).sched_priority == priority
            ):
                continue  # raised by an earlier session of this process
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (FileNotFoundError, ProcessLookupError):  # the thread ended
            continue
        except PermissionError as err:
            log.warning(
                "cannot raise the Zenoh network threads to SCHED_FIFO %d (%s; needs CAP_SYS_NICE): they "
                "keep normal priority",
                priority,
                err,
            )
            return raised
        raised += 1
    if raised:
        log.info("%d Zenoh network threads at SCHED_FIFO priority %d", raised, priority)
    elif not found:
        log.warning("found no Zenoh network threads to raise (named %s)", _NETWORK_THREAD.pattern)
    return raised


def raise_thread_priority(priority: int, what: str, *, log: logging.Logger = log) -> bool:
    """Put the calling thread under SCHED_FIFO at `priority` (1-99); False, with a warning naming `what`,
    where that is not allowed (no CAP_SYS_NICE or RLIMIT_RTPRIO, not Linux): it keeps running at its
    priority. Logged on `log` (the caller's)."""
    if not 1 <= priority <= 99:
        raise ValueError(f"real-time priority must be in [1, 99], got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as err:  # PermissionError; AttributeError: no sched_* (not Linux)
        log.warning(
            "cannot run %s under SCHED_FIFO %d (%s; needs CAP_SYS_NICE): it keeps normal priority",
            what,
            priority,
            err,
        )
        return False
    log.info("%s at SCHED_FIFO priority %d", what, priority)
    return True


def prompt_callbacks(interval_s: float = GIL_SWITCH_INTERVAL_S) -> None:
    """Shorten CPython's GIL switch interval (default 5 ms) for a process that receives over Zenoh.

    Zenoh hands every sample to a callback on one of its own threads, which needs the GIL. While the main
    thread computes (a robot process's control round, the edge's planner), a waiting callback gets the GIL
    only when the holder is asked to drop it, after the switch interval; and a loop that releases the GIL
    (a put, a wait) queues behind the computing thread again each time. At 1 ms, receipts are stamped and
    loop passes finish within about a millisecond of their turn instead of five."""
    sys.setswitchinterval(interval_s)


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


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """Set `stop` on SIGINT/SIGTERM while inside (main thread only); restore the old handlers after. The
    stop of every long-running `edgefleet` server command."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, frame: FrameType | None) -> None:
        log.info("%s received: stopping", signal.Signals(signum).name)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in _STOP_SIGNALS}
    try:
        yield
    finally:
        _restore(previous)


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


@contextmanager
def interrupt_on_signals() -> Iterator[None]:
    """Raise KeyboardInterrupt on SIGINT and SIGTERM while inside; restore the old handlers after. The
    stop of a command that runs a fleet of children (demo, measure, chaos), which stops them as it
    unwinds. Explicit for SIGINT too: a process started in the background inherits SIGINT ignored."""
    previous = {sig: signal.signal(sig, _interrupt) for sig in _STOP_SIGNALS}
    try:
        yield
    finally:
        _restore(previous)


def _restore(previous: dict[signal.Signals, Any]) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)  # None: set outside Python


__all__ = [
    "GIL_SWITCH_INTERVAL_S",
    "PauseWatch",
    "freeze_startup_heap",
    "interrupt_on_signals",
    "prioritize_network_threads",
    "prompt_callbacks",
    "raise_thread_priority",
    "stop_on_signals",
    "watch_pauses",
]
