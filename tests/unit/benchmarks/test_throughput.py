"""`edgefleet bench throughput`'s pieces that need no fleet: the observer's bookkeeping (gaps, near misses,
collisions, time shares, tasks, deadlocks) fed synthetic poses and statuses, the free-flow time, the
report, and the refusals of bad arguments."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from benchmarks.throughput import RunSpec, free_flow_ratios
from benchmarks.throughput_report import markdown
from benchmarks.throughput_watch import Task, ThroughputWatch, WatchConfig, turn_angles_rad
from edgefleet.cli import main
from shared.maps.scenario import load_scenario
from shared.messages import Pose, Route, Status
from shared.transport import Received
from tests.support.paths import ROOT

S = 1_000_000_000
T0 = 1_000 * S
SMALL = ROOT / "scenarios" / "warehouse-small.toml"


def _pose(rid: str, t_ns: int, x: float, y: float = 0.0, *, heading: float = 0.0, v: float = 0.0) -> Pose:
    return Pose(rid, 1 + t_ns // (S // 10), t_ns, x, y, heading, speed_mps=v)


def _status(rid: str, t_ns: int, mode: str = "tracking", goal: str = "", reached: int = 0) -> Status:
    return Status(rid, 1 + t_ns // (S // 10), t_ns, mode, goal_id=goal, goals_reached=reached)  # type: ignore[arg-type]


def _watch(**cfg: float) -> ThroughputWatch:
    w = ThroughputWatch({"a": 0.25, "b": 0.25}, cfg=WatchConfig(**cfg))
    w.start(0)
    return w


def _approach(w: ThroughputWatch, gaps_m: list[float]) -> None:
    """Robots a and b on one line, the gap between their discs at each sample as given."""
    for k, gap in enumerate(gaps_m):
        t = T0 + k * S // 10
        w.on_message(_pose("a", t, 0.0))
        w.on_message(_pose("b", t, 0.5 + gap))
        w.sample(t)


def test_a_pair_closer_than_the_safety_distance_is_one_near_miss_until_it_clears_it() -> None:
    w = _watch(safety_m=0.3, rearm_m=0.05)
    _approach(w, [1.0, 0.5, 0.29, 0.2, 0.32, 0.25, 0.4, 0.1, 1.0])
    assert w.near_misses == 2  # 0.29 (0.32 did not clear 0.35), then 0.1 after 0.4 cleared it
    assert w.collisions == 0
    assert w.summary()["min_gap_m"] == pytest.approx(0.1)


def test_robots_in_contact_are_one_collision_until_they_part() -> None:
    w = _watch()
    _approach(w, [0.5, -0.01, -0.02, 0.01, -0.01, 0.2, -0.05])
    assert w.collisions == 2  # 0.01 is not apart (5 cm rearm); 0.2 is
    assert w.near_misses == 1  # 0.2 did not clear the safety distance (0.35 with the rearm)
    assert w.summary()["min_gap_m"] == pytest.approx(-0.05)


def test_a_pose_is_carried_forward_to_the_sample_s_instant() -> None:
    w = _watch()
    w.on_message(_pose("a", T0 - S // 10, 0.0, v=0.5))  # 100 ms old, driving at b: 5 cm further
    w.on_message(_pose("b", T0, 1.0))
    w.sample(T0)
    assert w.closest_gaps_m == [pytest.approx(1.0 - 0.05 - 0.5)]
    w.on_message(_pose("b", T0 + S, 1.0))
    w.sample(T0 + S)  # a's pose is now 1.1 s old: not carried forward, no pair to measure
    assert len(w.closest_gaps_m) == 1


def test_time_goes_to_each_robot_s_current_mode() -> None:
    w = _watch()
    w.on_message(_status("a", T0, "tracking"))
    w.on_message(_status("b", T0, "avoiding"))
    w.sample(T0)
    w.sample(T0 + 2 * S)
    w.on_message(_status("b", T0 + 2 * S, "holding"))
    w.sample(T0 + 3 * S)
    w.on_message(_status("a", T0 + 3 * S, "arrived"))
    w.sample(T0 + 4 * S)
    assert w.mode_s == {"moving": 3.0, "avoiding": 2.0, "holding": 2.0, "waiting": 1.0}
    assert w.summary()["time_shares"]["moving"] == pytest.approx(3 / 8)


def test_a_task_runs_from_the_status_naming_its_goal_to_the_one_counting_it() -> None:
    w = _watch()
    w.on_message(_pose("a", T0, 1.0, 2.0, heading=0.5))
    w.on_message(_status("a", T0, "tracking", goal="a-g1", reached=0))
    w.on_message(Route("a", 1, T0, 0, [(1.0, 2.0), (5.0, 2.0), (5.0, 6.0)], 3, 3.0, goal_id="a-g1"))
    w.on_message(_status("a", T0 + 20 * S, "tracking", goal="a-g1", reached=0))
    assert w.tasks == []
    w.on_message(_status("a", T0 + 30 * S, "arrived", goal="a-g1", reached=1))
    (task,) = w.tasks
    assert (task.start_xy, task.start_heading_rad, task.goal_xy) == ((1.0, 2.0), 0.5, (5.0, 6.0))
    assert task.duration_s == 30.0
    w.on_message(_status("a", T0 + 31 * S, "tracking", goal="a-g2", reached=1))
    assert w.summary()["tasks"] == 1  # the next one has not ended


def test_a_leg_to_a_parking_spot_is_no_task() -> None:
    w = ThroughputWatch({"a": 0.25}, parking=((5.0, 6.0),))
    w.start(0)
    w.on_message(_pose("a", T0, 1.0, 2.0))
    for k, goal in enumerate(((5.0, 6.0), (9.0, 2.0))):  # to the spot, then to a station
        gid, t = f"a-g{k + 1}", T0 + 40 * k * S
        w.on_message(_status("a", t, "tracking", goal=gid, reached=k))
        w.on_message(Route("a", 1 + k, t, 0, [(1.0, 2.0), goal], 2, 3.0, goal_id=gid))
        w.on_message(_status("a", t + 30 * S, "arrived", goal=gid, reached=k + 1))
    (task,) = w.tasks
    assert task.goal_xy == (9.0, 2.0)
    assert (w.summary()["tasks"], w.summary()["parking_legs"]) == (1, 1)


def test_a_task_reached_before_the_measurement_started_is_not_counted() -> None:
    w = ThroughputWatch({"a": 0.25})
    w.on_message(_pose("a", T0, 1.0))
    w.on_message(_status("a", T0, goal="a-g1"))
    w.on_message(_status("a", T0 + S, goal="a-g1", reached=1))
    w.start(T0 + S)
    w.on_message(_status("a", T0 + 2 * S, goal="a-g2", reached=1))
    w.on_message(_status("a", T0 + 9 * S, goal="a-g2", reached=2))
    assert [t.goal_id for t in w.tasks] == ["a-g2"]


def _stand(w: ThroughputWatch, xs: list[float], *, goal: str = "a-g1") -> int:
    """Robot a with goal `goal`, at x = xs[k] at second k; the last sample's time."""
    t = T0
    w.on_message(_pose("a", t, xs[0]))
    w.on_message(_status("a", t, goal=goal))
    for k, x in enumerate(xs):
        t = T0 + k * S
        w.on_message(_pose("a", t, x))
        w.sample(t)
    return t


def test_a_robot_with_a_goal_that_does_not_progress_for_30_s_is_in_a_deadlock_until_it_moves() -> None:
    w = _watch(deadlock_m=0.5, deadlock_s=30.0)
    xs = [0.01 * (k % 3) for k in range(45)] + [0.6, 1.2, 1.8]  # 45 s within 2 cm, then on its way
    _stand(w, xs)
    w.finish(T0 + 60 * S)
    assert w.deadlocks_s == [45.0]
    s = w.summary()
    assert (s["deadlocks"], s["longest_deadlock_s"], s["deadlocks_over_60s"]) == (1, 45.0, 0)


def test_slow_progress_is_no_deadlock_and_one_still_stuck_at_the_end_counts_its_length() -> None:
    w = _watch(deadlock_m=0.5, deadlock_s=30.0)
    _stand(w, [0.02 * k for k in range(100)])  # 0.6 m every 30 s
    assert w.deadlocks_s == []
    w2 = _watch(deadlock_m=0.5, deadlock_s=30.0)
    end = _stand(w2, [3.0] * 80)
    w2.finish(end)
    assert w2.deadlocks_s == [79.0]
    assert w2.summary()["deadlocks_over_60s"] == 1


def test_a_robot_without_a_goal_standing_still_is_not_in_a_deadlock() -> None:
    w = _watch(deadlock_m=0.5, deadlock_s=30.0)
    w.on_message(_status("a", T0, "idle"))
    for k in range(60):
        w.on_message(_pose("a", T0 + k * S, 1.0))
        w.sample(T0 + k * S)
    w.finish(T0 + 60 * S)
    assert w.deadlocks_s == []


def test_turns_count_from_the_heading_onto_the_first_leg_and_at_every_vertex() -> None:
    assert turn_angles_rad(0.0, [(0, 0), (1, 0), (1, 1)]) == pytest.approx(math.pi / 2)
    assert turn_angles_rad(math.pi, [(0, 0), (1, 0)]) == pytest.approx(math.pi)
    assert turn_angles_rad(0.0, [(0, 0), (0, 0)]) == 0.0


def test_the_free_flow_ratio_is_the_task_time_over_the_shortest_path_at_speed_plus_its_turns() -> None:
    scenario = load_scenario(SMALL)
    a, b = scenario.stations[0].position, scenario.stations[1].position
    spec = RunSpec(SMALL, 1, "sa", 60.0, 1, 0, 0.3, 0.5, 1.0)
    from edge_server.planning import PlanningWorld, PlanProblem, make_planner

    radius = scenario.robots[0].radius_m
    assert scenario.hidden_obstacles  # the free-flow path goes round them too: they stand on the floor
    world = PlanningWorld(scenario.grid, robot_radius_m=radius, extra_obstacles=scenario.hidden_obstacles)
    (res,) = make_planner("visibility").plan(world, [PlanProblem(a, b)])
    free_s = res.length_m / 0.5 + turn_angles_rad(0.0, res.waypoints) / 1.0
    rid = scenario.robots[0].robot_id
    task = Task(rid, "g", 0, a, 0.0, end_ns=int(2 * free_s * S), goal_xy=b)
    unfinished = Task(rid, "h", 0, a, 0.0)
    assert free_flow_ratios(scenario, [task, unfinished], spec) == [pytest.approx(2.0, rel=1e-6)]


def _row(planner: str, n: int, tph: float) -> dict[str, object]:
    return {"scenario": "hall", "robots": n, "planner": planner, "tasks_per_robot_hour": tph, "tasks": 3}


def test_the_report_compares_each_planner_with_the_first_at_each_fleet_size() -> None:
    cfg = {
        "command": "edgefleet bench throughput",
        "host": "h",
        "safety_m": 0.3,
        "cruise_speed_mps": 0.5,
        "turn_rate_radps": 1.0,
        "deadlock": {"progress_m": 0.5, "window_s": 30.0},
    }
    rows = [_row("sa", 10, 20.0), _row("visibility", 10, 25.0), _row("sa", 25, 10.0)]
    text = markdown({"config": cfg, "runs": rows})
    assert "| hall | 10 | 20.0 | 25.0 | 1.25 |" in text
    assert "| hall | 25 | 10.0 | - | - |" in text  # a missing run is a dash, not an error


def test_unknown_planners_and_bad_scenarios_are_refused_before_anything_starts(
    tmp_path: pytest.TempPathFactory, caplog: pytest.LogCaptureFixture
) -> None:
    assert main(["bench", "throughput", "--planners", "sa,warp"]) == 2
    assert "unknown warp" in caplog.text
    bad = tmp_path / "bad.toml"  # type: ignore[operator]
    bad.write_text("not toml [")
    assert main(["bench", "throughput", "--scenarios", str(bad)]) == 2
    assert "bad.toml" in caplog.text
    with pytest.raises(SystemExit):
        main(["bench", "throughput", "--robots", "0"])
    with pytest.raises(SystemExit):
        main(["bench", "throughput", "--resolution", "maybe"])
    assert main(["bench", "throughput", "--pallets", "-1"]) == 2
    assert "--pallets must be 0 or more" in caplog.text
    small = str(SMALL)
    assert main(["bench", "throughput", "--scenarios", small, "--pallets", "500"]) == 2
    assert "no room for pallet" in caplog.text


def test_a_run_without_resolution_is_labelled_so_in_the_a_b() -> None:
    from benchmarks.throughput import coordination

    on = RunSpec(SMALL, 1, "visibility", 60.0, 1, 0, 0.3, 0.5, 1.0)
    off = RunSpec(SMALL, 1, "visibility", 60.0, 1, 0, 0.3, 0.5, 1.0, resolution=False)
    assert (coordination(on), coordination(off)) == ("visibility", "visibility (no resolution)")
    cfg = {
        "command": "c",
        "host": "h",
        "safety_m": 0.3,
        "cruise_speed_mps": 0.5,
        "turn_rate_radps": 1.0,
        "deadlock": {"progress_m": 0.5, "window_s": 30.0},
    }
    rows = [{**_row("visibility", 25, 16.0), "coordination": coordination(on)}]
    rows.append({**_row("visibility", 25, 8.0), "coordination": coordination(off)})
    text = markdown({"config": cfg, "runs": rows})
    assert "| hall | 25 | 16.0 | 8.0 | 0.50 |" in text


def test_the_first_stamped_route_for_a_goal_answers_it_and_a_later_stamped_one_a_replan() -> None:
    w = _watch()
    w.on_message(_route(1, "a-g1", cause_ns=T0), Received("k", b"", T0 + 20_000_000))
    w.on_message(_route(2, "a-g1", cause_ns=0), Received("k", b"", T0 + S))  # the tick's refinement
    w.on_message(_route(3, "a-g1", cause_ns=T0 + 2 * S), Received("k", b"", T0 + 2 * S + 40_000_000))
    w.on_message(_route(4, "a-g1", cause_ns=T0 + 2 * S), Received("k", b"", T0 + 3 * S))  # same cause
    w.on_message(_route(5, "a-g2", cause_ns=0), Received("k", b"", T0 + 3 * S))  # not measured
    s = w.summary()
    assert (s["goal_to_route_count"], s["goal_to_route_p50_s"]) == (1, pytest.approx(0.02))
    assert (s["replan_to_route_count"], s["replan_to_route_max_s"]) == (1, pytest.approx(0.04))
    assert "sighting_to_route_p99_s" not in s  # the edge's metrics tell sightings apart (its rows)
    early = ThroughputWatch({"a": 0.25})  # before the measurement starts: its goal is known, not timed
    early.on_message(_route(1, "a-g1", cause_ns=T0), Received("k", b"", T0 + S))
    early.start(T0 + S // 2)
    early.on_message(_route(2, "a-g2", cause_ns=T0), Received("k", b"", T0 + S))  # caused before the start
    early.on_message(_route(3, "a-g1", cause_ns=T0 + 2 * S), Received("k", b"", T0 + 3 * S))
    assert early.summary()["goal_to_route_count"] == 0
    assert early.summary()["replan_to_route_count"] == 1


def _route(seq: int, goal: str, *, cause_ns: int) -> Route:
    return Route("a", seq, T0, 0, [(0.0, 0.0), (4.0, 0.0)], 2, 3.0, goal_id=goal, cause_stamp_ns=cause_ns)


def test_the_row_takes_sighting_to_route_and_the_plan_time_per_problem_from_the_edge() -> None:
    from benchmarks.throughput_row import edge_stats

    stats = {"count": 40, "p50": 0.05, "p99": 0.09, "max": 0.2}
    metrics = {
        "sighting_to_route_s": {"robot": stats, "edge": {"count": 40, "p99": 0.08}},
        "goal_to_route_s": {"robot": {"count": 9, "p99": 0.3}},
        "plan_time_s": {"count": 10, "p50": 0.4, "p99": 0.9},
        "plan_batch": {"p50": 2, "mean": 4.0, "max": 9},
        "plan_fast_s": {"count": 10, "p50": 0.08},
        "quick_time_s": {"count": 30, "mean": 0.006},
        "quick_batch": {"count": 30, "mean": 3.0},
        "deadlock_resolutions": {"detour": 3, "yield": 1, "released": 1},
    }
    row = edge_stats(metrics)
    assert (row["sighting_to_route_p99_s"], row["sighting_to_route_count"]) == (0.09, 40)
    assert row["sighting_to_route_max_s"] == 0.2 and row["edge_goal_to_route_p99_s"] == 0.3
    assert row["plan_per_problem_s"] == pytest.approx(0.1)
    assert row["quick_per_problem_s"] == pytest.approx(0.002) and row["quick_calls"] == 30
    assert row["plan_fast_per_problem_s"] == pytest.approx(0.02)
    assert row["deadlock_resolutions"] == {"detour": 3, "yield": 1, "released": 1}
    assert edge_stats({})["sighting_to_route_p99_s"] is None and edge_stats({})["plan_per_problem_s"] is None
    assert edge_stats({})["quick_per_problem_s"] is None


def test_the_report_gives_each_coordinations_plan_time_over_the_visibility_planners() -> None:
    from benchmarks.throughput_report import plan_time_lines

    rows = [
        {
            "scenario": "s",
            "robots": 10,
            "planner": "tiered",
            "plan_per_problem_s": 0.3,
            "plan_fast_per_problem_s": 0.05,
            "quick_per_problem_s": 0.002,
        },
        {"scenario": "s", "robots": 10, "planner": "visibility", "plan_per_problem_s": 0.1},
        {"scenario": "s", "robots": 25, "planner": "tiered", "plan_per_problem_s": 0.5},
    ]
    _head, _rule, tiered, vis, alone = plan_time_lines(rows)
    assert tiered == "| s | 10 | tiered | 0.3000 | 3.00 | 0.0500 | 0.50 | 0.0020 | 0.02 |"
    assert vis == "| s | 10 | visibility | 0.1000 | 1.00 | - | - | - | - |"
    assert alone == "| s | 25 | tiered | 0.5000 | - | - | - | - | - |"  # no visibility run at 25
    assert plan_time_lines(rows[:1]) == ["(no visibility run in this sweep: no ratio)"]


def test_each_robot_process_s_control_loop_summary_is_read_from_its_log(tmp_path: Path) -> None:
    from benchmarks.fleet_logs import loop_summary
    from benchmarks.throughput_row import control_loops

    line = (
        "2026-12-25 05:15:16,423 INFO robot_agent.fleet: control loop: 11940 rounds, "
        "0.836 ms CPU per robot tick, 265 overruns\n"
    )
    (tmp_path / "robot-0.log").write_text("2026-12-25 05:05:00,000 INFO x: started\n" + line)
    (tmp_path / "robot-1.log").write_text("killed before its summary\n")
    (tmp_path / "edge.log").write_text(line)  # not a robot process
    assert control_loops(tmp_path) == {
        "robot-0": {"rounds": 11940, "cpu_ms_per_tick": 0.836, "overruns": 265},
        "robot-1": None,
    }
    last = loop_summary(line + line.replace("265 overruns", "3 overruns"))
    assert last is not None and last["overruns"] == 3  # the last summary counts
