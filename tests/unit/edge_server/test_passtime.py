"""The loop's pass timer: the slowest pass of a window, by stage, logged when the window closes."""

from __future__ import annotations

import logging

import pytest

from edge_server.passtime import PassTimer


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def one_pass(timer: PassTimer, clock: FakeClock, stages: dict[str, float]) -> str | None:
    timer.start()
    for name, took in stages.items():
        clock.t += took
        timer.mark(name)
    return timer.finish()


def test_the_slowest_pass_of_a_window_is_logged_by_stage(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    timer = PassTimer(slow_s=0.03, window_s=1.0, clock=clock)
    assert one_pass(timer, clock, {"ingest": 0.002, "fuse": 0.001}) is None
    assert one_pass(timer, clock, {"ingest": 0.004, "fuse": 0.070, "report": 0.010}) is None
    assert one_pass(timer, clock, {"ingest": 0.040}) is None  # slow, but not the slowest
    assert timer.slow_passes == 2
    clock.t += 1.0
    with caplog.at_level(logging.INFO, logger="edge_server.passtime"):
        line = one_pass(timer, clock, {"ingest": 0.001})
    assert line is not None
    assert "84.0 ms (ingest 4.0, fuse 70.0, report 10.0)" in line
    assert "2 pass(es) over 30 ms" in line
    assert line in caplog.text
    # the next window starts afresh
    assert timer.slowest is None and timer.slow_passes == 0


def test_a_window_without_a_slow_pass_logs_nothing() -> None:
    clock = FakeClock()
    timer = PassTimer(slow_s=0.03, window_s=1.0, clock=clock)
    for _ in range(5):
        assert one_pass(timer, clock, {"ingest": 0.01, "report": 0.01}) is None
        clock.t += 0.3
    assert timer.slowest is None  # the window closed (after 1 s) with nothing to say


def test_stages_under_half_a_millisecond_are_left_out() -> None:
    clock = FakeClock()
    timer = PassTimer(slow_s=0.01, window_s=0.05, clock=clock)
    line = one_pass(timer, clock, {"ingest": 0.0001, "deadlocks": 0.06})
    assert line is not None and "(deadlocks 60.0)" in line


@pytest.mark.parametrize("slow_s, window_s", [(0.0, 1.0), (0.01, 0.0), (-1.0, 1.0)])
def test_bad_thresholds_are_refused(slow_s: float, window_s: float) -> None:
    with pytest.raises(ValueError, match="must be positive"):
        PassTimer(slow_s=slow_s, window_s=window_s)
