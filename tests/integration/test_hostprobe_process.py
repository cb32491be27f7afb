"""benchmarks.hostprobe's WakeProbe as a process of its own: a window's lines are its own."""

from __future__ import annotations

import time

from benchmarks.hostprobe import WakeProbe


def test_probe_process_reports_its_window_only() -> None:
    probe = WakeProbe(period_s=0.002)
    try:
        time.sleep(1.5)  # its first line is before the mark
        mark = probe.snapshot()
        deadline = time.monotonic() + 10.0
        while probe.report(mark)["wake_ups"] == 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        r = probe.report(mark)
    finally:
        probe.close()
    # one line is about a second of wake-ups (at most 500 at 2 ms); a loaded host wakes it later
    assert 10 <= r["wake_ups"] <= 1.2 * (time.monotonic() - mark) / 0.002
    assert 0.0 <= r["wake_delay_p50_ms"] <= r["wake_delay_p99_ms"]
    assert not probe.running, "closed with its process"
