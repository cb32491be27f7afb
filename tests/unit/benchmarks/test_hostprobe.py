"""benchmarks.hostprobe: the probe loop counts wake-ups, lateness and stalls; WakeProbe runs it as a
process of its own and adds up a window's lines."""

from __future__ import annotations

import time
from typing import Any

import pytest

from benchmarks.hostprobe import BIN_S, STALL_S, WakeProbe, probe_loop, summarize


def _run(sleeps: list[float], period_s: float = 0.002) -> list[dict[str, Any]]:
    """probe_loop with a sleep that oversleeps by sleeps[k] on its k-th call, stopped after them."""
    lines: list[dict[str, Any]] = []
    calls = 0

    def sleep(s: float) -> None:
        nonlocal calls
        time.sleep(s + sleeps[calls])
        calls += 1

    probe_loop(period_s, lines.append, stop=lambda: calls >= len(sleeps), sleep=sleep, every_s=0.05)
    return lines


def test_loop_counts_every_wake_up_and_the_late_ones() -> None:
    sleeps = [0.0] * 40
    sleeps[10] = 0.05  # one wake-up 50 ms late: a stall
    lines = _run(sleeps)
    assert len(lines) >= 2, "a line every 50 ms, and one at the end"
    assert sum(line["ups"] for line in lines) == 40
    assert sum(line["stalls"] for line in lines) == 1
    assert all(line["t0"] < line["t"] for line in lines)
    r = summarize(lines)
    assert r["wake_ups"] == 40
    assert r["wake_delay_max_ms"] >= 50.0
    assert r["wake_delay_p50_ms"] < 50.0 <= r["wake_delay_p999_ms"] + 1e3 * BIN_S
    assert r["wake_stalls_per_min"] > 0.0


def test_no_stall_without_late_wake_ups() -> None:
    r = summarize(_run([0.0] * 20))
    assert r["wake_ups"] == 20
    assert r["wake_stalls_per_min"] == 0.0
    assert r["wake_delay_max_ms"] < 1e3 * STALL_S


def test_summary_of_no_lines_is_empty() -> None:
    r = summarize([])
    assert r["wake_ups"] == 0
    assert r["wake_delay_p99_ms"] is None and r["wake_stalls_per_min"] is None


def test_period_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="period_s"):
        WakeProbe(period_s=0.0)
