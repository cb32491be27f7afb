"""`edgefleet robot` as a real process against a real Zenoh router on 127.0.0.1 (multicast off, no mocks),
and the start poses it gives robots the scenario does not list."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np
import pytest

from robot_agent.agent_cli import DEFAULT_SCENARIO, robot_ids
from robot_agent.fleet import spawn_starts
from shared.codec import decode_for_key
from shared.keys import Keys, RobotTopic, parse_key
from shared.maps.scenario import load_scenario
from shared.messages import Pose
from shared.transport import Inbox, PresenceEvent, Received, ZenohTransport
from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(120)

KEYS = Keys("clitest")
WAIT_S = 40.0


def _wait(cond: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False


def test_two_robots_publish_poses_and_liveliness_then_stop_cleanly_on_sigint(
    router_endpoint: str, client: ZenohTransport
) -> None:
    poses: Inbox[Received] = Inbox()
    presence: Inbox[PresenceEvent] = Inbox()
    client.subscribe(KEYS.all_robots(RobotTopic.POSE), poses)
    client.watch_presence(KEYS.alive_robots(), presence)
    argv = [sys.executable, "-m", "edgefleet", "robot", "--count", "2", "--fleet", KEYS.fleet]
    argv += ["--connect", router_endpoint, "--pose-rate-hz", "10"]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        seen_poses: dict[str, Pose] = {}
        alive: dict[str, bool] = {}

        def collect() -> bool:
            for sample in poses.drain():
                msg = decode_for_key(sample.key, sample.payload)  # a valid pose of the key's robot
                assert isinstance(msg, Pose)
                seen_poses[msg.robot_id] = msg
            for event in presence.drain():
                robot_id = parse_key(event.key).robot_id
                assert robot_id is not None
                alive[robot_id] = event.alive
            return set(seen_poses) == {"r1", "r2"} and alive == {"r1": True, "r2": True}

        assert _wait(collect, WAIT_S), (seen_poses, alive, proc.poll())
        scenario = load_scenario(ROOT / DEFAULT_SCENARIO)
        for robot_id, pose in seen_poses.items():
            x, y, _ = scenario.robot(robot_id).start
            assert math.hypot(pose.x_m - x, pose.y_m - y) < 0.5  # no route: it stays where it started

        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out.decode(errors="replace")
        text = out.decode(errors="replace")
        assert "r1: started at" in text and "r2: started at" in text
        # its tokens went with its sessions
        assert _wait(lambda: collect() or alive == {"r1": False, "r2": False}, 10.0), alive
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)


def test_extra_robots_get_deterministic_starts_well_apart() -> None:
    scenario = load_scenario(ROOT / DEFAULT_SCENARIO)
    assert robot_ids(scenario, ids=None, count=2) == ["r1", "r2"]
    assert robot_ids(scenario, ids=None, count=6) == ["r1", "r2", "r3", "r4", "r5", "r6"]
    assert robot_ids(scenario, ids=["a", "r1"], count=None) == ["a", "r1"]
    taken = [r.start[:2] for r in scenario.robots]
    starts = spawn_starts(scenario, 8, taken=taken)
    assert starts == spawn_starts(scenario, 8, taken=taken)
    points = [*taken, *(s[:2] for s in starts)]
    gaps = [math.dist(a, b) for i, a in enumerate(points) for b in points[i + 1 :]]
    assert min(gaps) >= 2.0
    assert all(scenario.grid.is_free_point([s[:2]])[0] for s in starts)
    for x, y, _ in starts:
        assert all(o.signed_distance([(x, y)])[0] >= 1.0 for o in scenario.hidden_obstacles)


class _Ticker:
    """Stands in for a RobotAgent in run_loop: records the stamps it is ticked with, and spins a little."""

    def __init__(self, robot_id: str, work_s: Callable[[int], float] = lambda k: 0.002) -> None:
        self.robot_id = robot_id
        self.stamps: list[int] = []
        self.mode, self.goals_reached, self.distance_m = "idle", 0, 0.0
        self._work_s = work_s  # of its k-th tick
        self.pose = (0.0, 0.0, 0.0)

    def tick(self, now_ns: int) -> None:
        self.stamps.append(now_ns)
        end = time.perf_counter() + self._work_s(len(self.stamps) - 1)
        while time.perf_counter() < end:  # 2 ms of work, so the robots of a round tick at distinct times
            pass


def test_run_loop_keeps_its_rate_and_stamps_each_robot_when_it_ticks(
    caplog: pytest.LogCaptureFixture,
) -> None:
    import threading

    from robot_agent.fleet import run_loop

    agents = [_Ticker(f"r{k}") for k in range(3)]
    with caplog.at_level("INFO", logger="robot_agent.fleet"):
        rounds = run_loop(agents, rate_hz=20.0, stop=threading.Event(), duration_s=0.5)  # type: ignore[arg-type]
    assert 5 <= rounds <= 11  # 20 Hz for 0.5 s (a loaded machine may overrun a few)
    assert all(len(a.stamps) == rounds for a in agents)
    for k in range(rounds):
        a, b, c = (agent.stamps[k] for agent in agents)
        assert a < b < c, "a robot's stamp is the time its own tick ran, not the round's start"
        assert c - a >= 2_000_000  # the first robot's 2 ms of work lie between
    for agent in agents:
        gaps_ms = np.diff(agent.stamps) / 1e6
        assert np.all(gaps_ms > 30) and 40 < np.median(gaps_ms) < 70  # one robot: every 50 ms
    assert "ms CPU per robot tick" in caplog.text


def test_a_late_round_costs_no_tick_and_a_very_late_one_no_burst() -> None:
    """Every fourth round takes 1.8 periods: the next round starts at once and the schedule holds, so
    the loop still ticks at its rate (restarting the phase after each would lose 0.8 period each
    time). A round 3.5 periods late restarts the phase: the rounds after it are a period apart again."""
    import threading

    from robot_agent.fleet import run_loop

    late = _Ticker("r1", lambda k: 0.18 if k % 4 == 3 else 0.01)
    rounds = run_loop([late], rate_hz=10.0, stop=threading.Event(), duration_s=2.0)  # type: ignore[list-item]
    assert rounds >= 19  # 20 on schedule; restarting after each late round gives 16 or 17

    very_late = _Ticker("r1", lambda k: 0.35 if k == 2 else 0.005)
    run_loop([very_late], rate_hz=10.0, stop=threading.Event(), duration_s=1.2)  # type: ignore[list-item]
    gaps_ms = np.diff(very_late.stamps) / 1e6
    assert gaps_ms[2] >= 340  # the long tick
    assert np.all(gaps_ms[3:] >= 60)  # then a period apart, not a burst of rounds to catch up


def _realtime_allowed() -> bool:
    """Whether this process may put a thread under SCHED_FIFO (root or CAP_SYS_NICE), asked of a thread
    that ends at once."""
    import os
    import threading

    allowed: list[bool] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            allowed.append(True)
        except OSError:
            allowed.append(False)

    thread = threading.Thread(target=probe)
    thread.start()
    thread.join(timeout=5)
    return bool(allowed and allowed[0])


@pytest.mark.skipif(not _realtime_allowed(), reason="needs CAP_SYS_NICE to run a thread under SCHED_FIFO")
def test_a_raised_loop_runs_under_sched_fifo_leaves_idle_time_and_goes_back_to_normal(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Every round takes 1.5 periods: a loop at normal priority starts the next round at once; a raised
    one still sleeps a tenth of a period between rounds, so it never holds a whole core. It ticks under
    SCHED_FIFO and hands its thread back at normal priority."""
    import os
    import threading

    from robot_agent.fleet import REALTIME_IDLE_SHARE, run_loop

    policies: list[int] = []

    class _Recorder(_Ticker):
        def tick(self, now_ns: int) -> None:
            policies.append(os.sched_getscheduler(0))
            super().tick(now_ns)

    slow = _Recorder("r1", lambda k: 0.15)
    with caplog.at_level("INFO", logger="robot_agent.fleet"):
        rounds = run_loop([slow], rate_hz=10.0, stop=threading.Event(), duration_s=0.8, priority=3)  # type: ignore[list-item]
    assert rounds >= 3
    assert set(policies) == {os.SCHED_FIFO}
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    gaps_s = np.diff(slow.stamps) / 1e9
    assert np.all(gaps_s >= 0.15 + REALTIME_IDLE_SHARE * 0.1 - 1e-3), gaps_s
    assert "the control loop at SCHED_FIFO priority 3" in caplog.text


def test_a_loop_that_may_not_be_raised_warns_and_keeps_its_rate(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    import os
    import threading

    from robot_agent.fleet import raise_thread_priority, run_loop

    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    ticker = _Ticker("r1")
    with caplog.at_level("INFO", logger="robot_agent.fleet"):
        rounds = run_loop([ticker], rate_hz=20.0, stop=threading.Event(), duration_s=0.5, priority=5)  # type: ignore[list-item]
    assert 5 <= rounds <= 11
    assert "cannot run the control loop under SCHED_FIFO 5" in caplog.text
    with pytest.raises(ValueError, match=r"\[1, 99\]"):
        raise_thread_priority(0, "a loop")


def test_a_loop_priority_at_or_above_the_network_threads_is_refused(
    capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    from edgefleet.cli import main

    argv = ["robot", "--count", "1", "--loop-priority", "10", "--net-priority", "10"]
    assert main(argv) == 2
    assert "--loop-priority (10) must be below --net-priority (10)" in caplog.text


@pytest.mark.parametrize("first_late", [True, False])
@pytest.mark.parametrize(("rate_hz", "tick_hz", "jitter_ms"), [(10.0, 10.0, 45.0), (10.0, 20.0, 20.0)])
def test_pose_trigger_takes_every_due_tick_through_jitter_and_never_runs_fast(
    rate_hz: float, tick_hz: float, jitter_ms: float, first_late: bool
) -> None:
    """Ticks on a fixed schedule, each late by up to `jitter_ms` (robots late in a round tick late):
    the trigger fires once per period, not skipping one for a tick that came early against the last;
    at a control rate twice the pose rate, every other tick, not the ticks between (the first tick,
    which sets the phase, the latest of all or on time)."""
    from robot_agent.telemetry import RateTrigger

    rng = np.random.default_rng(7)
    every = RateTrigger(rate_hz, tick_hz)
    tick_ns = int(1e9 / tick_hz)
    n = 2000
    late = rng.uniform(0.0, jitter_ms * 1e6, size=n).astype(np.int64)
    late[0] = int(jitter_ms * 1e6) if first_late else 0
    fired = [k for k in range(n) if every.due(k * tick_ns + int(late[k]))]
    per_period = round(tick_hz / rate_hz)
    assert len(fired) == n // per_period
    assert np.all(np.diff(fired) == per_period)


@pytest.mark.parametrize("phase", [0.25, 0.75])
def test_a_phased_loop_starts_its_rounds_on_the_wall_clock_grid_even_after_a_very_late_one(
    phase: float,
) -> None:
    """Rounds at `phase` periods past each whole 100 ms of the wall clock, so two processes given 0 and
    0.5 take turns; after a round 2.5 periods late the next waits for its slot on the grid."""
    import threading

    from robot_agent.fleet import run_loop

    ticker = _Ticker("r1", lambda k: 0.25 if k == 3 else 0.001)
    run_loop([ticker], rate_hz=10.0, stop=threading.Event(), duration_s=1.5, phase=phase)  # type: ignore[list-item]
    stamps = np.array(ticker.stamps)
    past_slot_ms = ((stamps - int(phase * 1e8)) % 100_000_000) / 1e6  # how late after its slot
    assert len(stamps) >= 10
    assert np.median(past_slot_ms) < 15, past_slot_ms  # on any other phase: 25 ms or more on the median
    assert past_slot_ms[4] < 30 and np.diff(stamps)[3] >= 2.5e8, past_slot_ms  # after the long tick
    with pytest.raises(ValueError, match=r"phase must be in \[0, 1\)"):
        run_loop([ticker], rate_hz=10.0, stop=threading.Event(), duration_s=0.1, phase=1.0)  # type: ignore[list-item]


def test_a_loop_phase_out_of_range_is_refused(caplog: pytest.LogCaptureFixture) -> None:
    from edgefleet.cli import main

    assert main(["robot", "--count", "1", "--loop-phase", "1.5"]) == 2
    assert "--loop-phase must be in [0, 1), got 1.5" in caplog.text
