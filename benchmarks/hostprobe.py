"""How promptly this host wakes a sleeping thread: a probe for the benchmarks that load the machine.

A process of its own (`python -m benchmarks.hostprobe`, one thread, nothing else to do, so no GIL to
wait for) sleeps `period_s` over and over and counts how much later than asked it woke up. On an idle
host the delay stays well under a millisecond. Under load it shows what every waiting thread of the
measured processes meets on its way (a Zenoh network thread with a pose to send, a router thread, the
edge's receiving thread): a pose's age is a chain of such wake-ups. It costs a few hundredths of a
millisecond per wake-up, 200 a second by default.

The probe prints one JSON line a second: {"t0", "t": the second's start and end, CLOCK_MONOTONIC s (one
clock for every process of the host), "counts": [[bin, n], ...] (0.5 ms bins of lateness), "max_s", "stalls" (wake-ups 30 ms or more
late), "ups"}; `WakeProbe` starts it and adds up the lines of a window.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import IO, Any

from edge_server.metric_stats import Histogram

STALL_S = 0.030  # a wake-up this late counts as a stall
BIN_S = 0.0005


def probe_loop(
    period_s: float,
    emit: Callable[[dict[str, Any]], None],
    *,
    stop: Callable[[], bool] = lambda: False,
    sleep: Callable[[float], None] = time.sleep,
    every_s: float = 1.0,
) -> None:
    """Sleep `period_s` at a time until `stop()`; every `every_s` hand `emit` the figures of the wake-ups
    since the last line (and once more at the end)."""
    hist, max_s, stalls, ups = Histogram(bin_s=BIN_S), 0.0, 0, 0
    since = time.monotonic()
    while True:
        done = stop()
        now = time.monotonic()
        if ups and (done or now >= since + every_s):
            line = {
                "t0": since,
                "t": now,
                "counts": hist.counts(),
                "max_s": max_s,
                "stalls": stalls,
                "ups": ups,
            }
            emit(line)
            hist, max_s, stalls, ups = Histogram(bin_s=BIN_S), 0.0, 0, 0
            since = now
        if done:
            return
        t0 = time.monotonic()
        sleep(period_s)
        late_s = time.monotonic() - t0 - period_s
        hist.add(late_s)
        max_s = max(max_s, late_s)
        stalls += late_s >= STALL_S
        ups += 1


def summarize(lines: list[dict[str, Any]]) -> dict[str, Any]:
    """Wake-ups, their lateness p50/p99/p99.9 and max (ms), and stalls per minute, over `lines`."""
    total: dict[int, int] = {}
    for line in lines:
        for b, n in line["counts"]:
            total[int(b)] = total.get(int(b), 0) + int(n)
    counts = sorted(total.items())
    ups = sum(int(line["ups"]) for line in lines)
    span_s = sum(float(line["t"]) - float(line["t0"]) for line in lines)

    def ms(p: float) -> float | None:
        v = Histogram.percentile_of(counts, p, BIN_S)
        return None if v is None else 1e3 * v

    return {
        "wake_ups": ups,
        "wake_delay_p50_ms": ms(50),
        "wake_delay_p99_ms": ms(99),
        "wake_delay_p999_ms": ms(99.9),
        "wake_delay_max_ms": 1e3 * max(float(line["max_s"]) for line in lines) if lines else None,
        "wake_stalls_per_min": sum(int(line["stalls"]) for line in lines) * 60.0 / span_s if span_s else None,
    }


class WakeProbe:
    """The probe process, from construction until `close()`; `snapshot()` marks a window's start and
    `report(mark)` gives its figures since then (of the probe's lines that began after the mark)."""

    def __init__(self, period_s: float = 0.005) -> None:
        if not 0.0 < period_s <= 1.0:
            raise ValueError(f"period_s must be in (0, 1], got {period_s}")
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "benchmarks.hostprobe", "--period-s", str(period_s)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        self._lines: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        assert self._proc.stdout is not None
        self._reader = threading.Thread(target=self._read, args=(self._proc.stdout,), daemon=True)
        self._reader.start()

    def _read(self, out: IO[str]) -> None:
        for text in out:
            try:
                line = json.loads(text)
            except ValueError:
                continue
            with self._lock:
                self._lines.append(line)

    @property
    def running(self) -> bool:
        """Whether the probe process is still alive (it is until `close()`, unless it died)."""
        return self._proc.poll() is None

    def snapshot(self) -> float:
        """A mark to measure a window from (CLOCK_MONOTONIC, the probe's clock too)."""
        return time.monotonic()

    def report(self, mark: float) -> dict[str, Any]:
        with self._lock:
            lines = [line for line in self._lines if line["t0"] >= mark]
        return summarize(lines)

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=5.0)
        self._reader.join(timeout=5.0)
        if self._proc.stdout is not None:
            self._proc.stdout.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.hostprobe", description=__doc__.split("\n")[0])
    p.add_argument("--period-s", type=float, default=0.005, help="sleep per wake-up, s (default 0.005)")
    args = p.parse_args(argv)
    if not 0.0 < args.period_s <= 1.0:
        p.error(f"--period-s must be in (0, 1], got {args.period_s}")

    def emit(line: dict[str, Any]) -> None:
        sys.stdout.write(json.dumps(line) + "\n")
        sys.stdout.flush()

    with contextlib.suppress(KeyboardInterrupt, BrokenPipeError):  # stopped, or its reader went away
        probe_loop(args.period_s, emit)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
