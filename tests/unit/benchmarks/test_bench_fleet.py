"""`edgefleet bench fleet`'s pieces that need no fleet: the robots' own pose counts read from their
logs, the robots its own subscriber watches, and the report with figures missing."""

from __future__ import annotations

import pytest

from benchmarks.fleet import COLUMNS, WATCH_EVERY, markdown, published_counts, watched_robots
from benchmarks.fleet import DEFAULT_SCENARIO as SCENARIO
from benchmarks.fleet_logs import PUBLISHED_RE, pose_rate_hz, robot_run_s, tick_rate_hz
from shared.maps.scenario import load_scenario

LOG = """2026-12-21 00:34:15,417 INFO robot_agent.agent_cli: stopping 3 robot(s) after 127 ticks
2026-12-21 00:34:15,418 INFO robot_agent.agent_cli: r1: published 127 poses
2026-12-21 00:34:15,418 INFO robot_agent.agent_cli: r_2-b: published 126 poses
2026-12-21 00:34:15,418 INFO robot_agent.agent_cli: r3: published 0 poses
2026-12-21 00:34:15,419 INFO robot_agent.agent_cli: r4: published 12 poses and more
"""


def test_published_counts_come_from_each_robot_s_closing_line() -> None:
    got = {rid: int(n) for rid, n in PUBLISHED_RE.findall(LOG)}
    assert got == {"r1": 127, "r_2-b": 126, "r3": 0}


def test_a_robot_without_its_count_is_an_error_naming_it() -> None:
    assert published_counts([LOG], ["r1", "r3"]) == {"r1": 127, "r3": 0}
    with pytest.raises(ValueError, match=r"1 robot\(s\) logged no pose count as they stopped \(r4\)"):
        published_counts([LOG], ["r1", "r4"])


RUN_LOG = """2026-12-21 00:33:00,100 INFO robot_agent.agent_cli: r1: started at (3.00, 2.00) heading 90 deg
2026-12-21 00:33:00,500 INFO robot_agent.agent_cli: r3: started at (9.00, 2.00) heading 90 deg
2026-12-21 00:33:02,500 INFO robot_agent.fleet: the control loop at SCHED_FIFO priority 5
2026-12-21 00:33:02,500 INFO robot_agent.fleet: control loop: 3 robot(s) at 10 Hz
2026-12-21 00:33:15,000 INFO x: control loop: 125 rounds, 0.5 ms CPU per robot tick, 0 overruns
""" + LOG.replace("00:34:15", "00:33:15")


def test_rates_count_from_the_loop_s_start_and_the_pose_rate_is_the_slowest_robot_s() -> None:
    assert robot_run_s(RUN_LOG) == pytest.approx(12.917, abs=2e-3)  # 02,500 to 15,417
    assert tick_rate_hz(RUN_LOG) == pytest.approx(127 / 12.917, rel=1e-3)
    assert pose_rate_hz(RUN_LOG) == pytest.approx(0 / 12.917)  # r3 published none
    older = RUN_LOG.replace("control loop: 3 robot(s) at 10 Hz", "")  # before that line: the last agent
    assert robot_run_s(older) == pytest.approx(14.917, abs=2e-3)
    assert tick_rate_hz("no stop line") is None and pose_rate_hz("no stop line") is None


def test_the_benchmark_watches_every_tenth_robot_from_the_first() -> None:
    scenario = load_scenario(SCENARIO)
    ids = watched_robots(scenario, 100)
    assert len(ids) == 100 // WATCH_EVERY
    assert ids[0] == scenario.robots[0].robot_id
    assert watched_robots(scenario, 5) == [scenario.robots[0].robot_id]


def test_report_shows_a_dash_for_a_figure_a_run_lacks() -> None:
    config = {
        "command": "edgefleet bench fleet --robots 10",
        "host": "h (2 CPUs)",
        "processes": "min(N, 2 CPUs)",
        "robot_nice": 5,
        "net_priority": 10,
        "rate_hz": 10.0,
        "pose_rate_hz": 10.0,
        "scenario": "s.toml",
        "duration_s": 60,
    }
    text = markdown([{"robots": 10, "pose_loss": 0.0}], config)
    row = next(line for line in text.splitlines() if line.startswith("| 10 |"))
    assert row.count("|") == len(COLUMNS) + 1
    assert " - |" in row
    assert "SCHED_FIFO 10" in text
