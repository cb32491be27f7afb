"""benchmarks.hostprobe.WakeProbe: it counts its wake-ups, their lateness and the stalls in a window."""

from __future__ import annotations

import time

import pytest

from benchmarks.hostprobe import STALL_S, WakeProbe


def test_probe_counts_the_wake_ups_of_its_window_only() -> None:
    probe = WakeProbe(period_s=0.002)
    try:
        time.sleep(0.2)  # wake-ups before the mark are not the window's
        mark = probe.snapshot()
        time.sleep(0.3)
        r = probe.report(mark)
    finally:
        probe.close()
    # at most one wake-up per period; a loaded host wakes it later, so fewer (but some)
    assert 10 <= r["wake_ups"] <= 0.3 / 0.002 + 2
    assert 0.0 <= r["wake_delay_p50_ms"] <= r["wake_delay_p99_ms"] <= r["wake_delay_p999_ms"]
    assert r["wake_delay_max_ms"] >= 0.0


class _StallingProbe(WakeProbe):
    """Oversleeps by 50 ms on its third wake-up: a stall."""

    slept = 0

    def _sleep(self) -> None:
        type(self).slept += 1
        time.sleep(self.period_s + (0.05 if type(self).slept == 3 else 0.0))


def test_a_late_wake_up_is_a_stall_with_its_delay() -> None:
    probe = _StallingProbe(period_s=0.002)
    mark = probe.snapshot()
    try:
        deadline = time.monotonic() + 5.0
        while _StallingProbe.slept < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
        r = probe.report(mark)
    finally:
        probe.close()
    assert r["wake_delay_max_ms"] >= 50.0
    assert r["wake_stalls_per_min"] > 0.0
    assert r["wake_delay_max_ms"] / 1e3 >= STALL_S


def test_period_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="period_s"):
        WakeProbe(period_s=0.0)
