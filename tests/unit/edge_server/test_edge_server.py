"""The edge server and robot agents together on the in-memory bus (no network): the logic of fusion,
replanning, leases and goals, on a simulated clock. The same programs over real Zenoh processes are
tested in the e2e tests."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgspec
import numpy as np
import pytest

from edge_server.fusion import MapChange
from edge_server.planning import PlanningWorld
from edge_server.planning.separation import TimedPath
from edge_server.routes import (
    AWAITED_RECEIPTS,
    Polyline,
    ReplanReason,
    RobotPlan,
    RouteCause,
    RouteConfig,
    RouteDecision,
    polyline_project,
    remaining_route,
    route_cause,
    split_at,
)
from edge_server.server import EdgeConfig, EdgeServer, LoopPeriods, PlanningConfig
from shared.codec import decode, encode
from shared.keys import Keys
from shared.maps.scenario import load_scenario
from shared.membus import MemoryBus
from shared.messages import Goal, Pose, Route, Sightings
from shared.transport import Inbox, Received
from tests.support.memfleet import MemFleet
from tests.support.paths import DATA

TICK_NS = 50_000_000


@pytest.fixture
def crossing() -> Iterator[MemFleet]:
    fleet = MemFleet(load_scenario(DATA / "crossing.toml"), tasks=False)
    yield fleet
    fleet.close()


def _routes_of(fleet: MemFleet, robot_id: str) -> list[Route]:
    out = []
    for r in fleet.routes.drain():
        msg = decode(r.payload, expected=Route)
        if msg.robot_id == robot_id:
            out.append(msg)
    return out


def test_a_sighting_of_one_robot_reroutes_another(crossing: MemFleet) -> None:
    crate = load_scenario(DATA / "crossing.toml").hidden_obstacles[0]
    x0, _, x1, y1 = crate.bounds()
    grid = crossing.edge.scenario.grid
    world_with_crate = PlanningWorld(grid, robot_radius_m=0.25, extra_obstacles=[crate])
    sightings: Inbox[Received] = Inbox()
    crossing.probe.subscribe(Keys("demo").sightings("b"), sightings)
    crossing.step(1.0)
    first = _routes_of(crossing, "b")
    assert first, "b got no route"
    assert not world_with_crate.path_valid(first[0].waypoints)  # planned before anyone saw the crate
    b = crossing.agents["b"]
    rerouted: list[Route] = []
    while b.robot.x < x0 - 5.5:  # b's sensor reaches 5 m: it has not seen the crate yet
        crossing.step(0.5)
        rerouted += [r for r in _routes_of(crossing, "b") if r.map_version > first[0].map_version]
    assert rerouted, "b was never rerouted"
    assert rerouted[0].cause_stamp_ns > 0  # the replan is stamped with the sighting that caused it
    # the quick repair goes out in the fusion pass that saw the change, not at the next planning tick
    assert rerouted[0].stamp_ns - rerouted[0].cause_stamp_ns <= 0.05e9 + 2 * TICK_NS
    assert world_with_crate.path_valid(rerouted[-1].waypoints)  # its route now goes round the crate
    for s in sightings.drain():
        hits = np.asarray(decode(s.payload, expected=Sightings).hits).reshape(-1, 2)
        inside = (hits[:, 0] >= x0 - 0.1) & (hits[:, 0] <= x1 + 0.1) & (hits[:, 1] <= y1 + 0.1)
        assert not inside.any(), "b saw the crate itself"
    crossing.step(1.0)
    snap = crossing.edge.snapshot(crossing.now)
    assert snap["fleet"]["discovered_obstacles"] >= 1
    assert snap["sighting_to_route_s"]["robot"]["count"] >= 1  # b reported the rerouted route's latency


def _latency_counts(fleet: MemFleet) -> dict[str, tuple[int, int]]:
    """(robot side, edge side) sample counts of the goal- and sighting-to-route latencies."""
    snap = fleet.edge.snapshot(fleet.now)
    return {
        k: (snap[f"{k}_to_route_s"]["robot"]["count"], snap[f"{k}_to_route_s"]["edge"]["count"])
        for k in ("goal", "sighting")
    }


def test_route_latency_is_counted_under_the_cause_of_its_route() -> None:
    """A route a new goal caused counts its latency (the robot's receipt, the edge's publication) under
    goal_to_route and not sighting_to_route, one a sighting caused the other way round, and a refine
    (no measured cause, even with a stamp) under neither."""
    # b alone: nobody sees the crate in these 4 s (b's sensor reaches 5 m, it starts 15 m from it)
    fleet = MemFleet(load_scenario(DATA / "crossing.toml"), robots=["b"], tasks=False)
    try:
        fleet.step(1.0)  # b's first route answers its scenario goal
        plan = fleet.edge.plans["b"]
        first, *refined = fleet.routes_for("b")  # the goal's quick route, then the planning tick's
        assert first.cause_stamp_ns > 0
        assert all(r.cause_stamp_ns == 0 for r in refined)
        assert _latency_counts(fleet) == {"goal": (1, 1), "sighting": (0, 0)}
        assert plan.awaited_receipts == {}  # its receipt came, and counted once

        rec = fleet.edge.registry.record("b")
        assert rec.pose is not None
        sighting_ns = fleet.now - 20_000_000
        rest = plan.rest_of_route(rec.pose.x_m, rec.pose.y_m)
        fleet.edge.parts.sender.send(plan, rest, fleet.now, sighting_ns, cause="sighting")
        fleet.step(1.0)
        assert _latency_counts(fleet) == {"goal": (1, 1), "sighting": (1, 1)}

        fleet.probe.put(Keys("demo").goal("b"), encode(Goal("b", "client-1", fleet.now, 30.0, 9.0)))
        fleet.step(1.0)
        assert any(r.goal_id == "client-1" and r.cause_stamp_ns > 0 for r in fleet.routes_for("b"))
        assert _latency_counts(fleet) == {"goal": (2, 2), "sighting": (1, 1)}

        plan.request(ReplanReason.REFINE, fleet.now - 10_000_000)  # stamped: the robot measures it
        fleet.step(1.0)
        assert any(r.cause_stamp_ns > 0 for r in fleet.routes_for("b"))
        assert _latency_counts(fleet) == {"goal": (2, 2), "sighting": (1, 1)}
        assert plan.awaited_receipts == {}
    finally:
        fleet.close()


@pytest.mark.parametrize("fast", [True, False], ids=["fast goals", "tick only"])
def test_a_new_goal_is_answered_in_the_pass_that_takes_it_then_refined_by_the_tick(fast: bool) -> None:
    fleet = MemFleet(
        load_scenario(DATA / "crossing.toml"),
        robots=["b"],
        tasks=False,
        planning=PlanningConfig(iterations=60, fast_goals=fast),
    )
    try:
        fleet.step(2.0)
        fleet.drain_routes()
        counted = _latency_counts(fleet)["goal"][0]
        assert counted == 1  # the scenario goal's route
        goal = Goal("b", "client-1", fleet.now, 30.0, 9.0)
        fleet.probe.put(Keys("demo").goal("b"), encode(goal))
        fleet.tick()  # one pass of the edge takes the goal
        routes = fleet.routes_for("b")
        plan = fleet.edge.plans["b"]
        if fast:
            [quick] = routes
            assert (quick.goal_id, quick.cause_stamp_ns) == ("client-1", goal.stamp_ns)
            assert quick.waypoints[-1] == pytest.approx((30.0, 9.0))
            assert plan.pending is ReplanReason.REFINE or fleet.edge.parts.planner_runner.inflight is not None
        else:
            assert routes == []  # it waits for the planning tick
        fleet.step(1.0)
        later = [r for r in fleet.routes_for("b") if r.goal_id == "client-1"]
        assert later, "no route for the goal"
        stamps = {r.cause_stamp_ns for r in later}
        assert stamps == ({0} if fast else {goal.stamp_ns} | ({0} & stamps))
        fleet.step(1.5)  # a status at 1 Hz: the robot reports the latency of the route the goal caused,
        # also when a refined route replaced the quick one before the status went out
        assert _latency_counts(fleet)["goal"][0] == counted + 1
        snap = fleet.edge.snapshot(fleet.now)
        assert snap["quick_batch"]["count"] == (2 if fast else 0)  # the scenario goal's, then client-1's
        # every tick of the tiered planner says how long its fast stage (the exact paths) took
        assert snap["plan_fast_s"]["count"] == snap["plan_time_s"]["count"] > 0
    finally:
        fleet.close()


def test_route_receipts_name_the_cause_once_and_stay_bounded() -> None:
    assert route_cause(ReplanReason.GOAL, 5) == "goal"
    assert route_cause(ReplanReason.MAP, 5) == "sighting"
    assert route_cause(ReplanReason.GOAL, 0) == route_cause(ReplanReason.MAP, 0) == ""  # no stamp
    for reason in (ReplanReason.OFF_ROUTE, ReplanReason.BLOCKED, ReplanReason.RETRY, ReplanReason.REFINE):
        assert route_cause(reason, 5) == ""
    assert route_cause(None, 5) == ""
    assert RouteDecision("r1", np.zeros((1, 2)), 1, 5, cause="sighting").sighting
    assert not RouteDecision("r1", np.zeros((1, 2)), 1, 5, cause="goal").sighting

    plan = RobotPlan("r1", 0.25)
    w = np.array([[0.0, 0.0], [4.0, 0.0]])

    def send(cause: RouteCause) -> int:
        return plan.route_message(
            w, now_ns=10, term=1, map_version=1, cfg=RouteConfig(), cause_ns=5, cause=cause
        ).seq

    goal, sighting, refine = send("goal"), send("sighting"), send("")
    assert plan.route_receipt(refine) is None
    assert plan.route_receipt(sighting) == "sighting"
    assert plan.route_receipt(goal) == "goal"
    assert plan.route_receipt(goal) is None and plan.route_receipt(sighting) is None  # once each
    assert plan.route_receipt(999) is None
    seqs = [send("goal") for _ in range(AWAITED_RECEIPTS + 5)]  # receipts that never come: the oldest go
    assert list(plan.awaited_receipts) == seqs[5:]
    assert plan.route_receipt(seqs[0]) is None and plan.route_receipt(seqs[-1]) == "goal"


def test_robot_drives_a_client_goal_and_arrives(crossing: MemFleet) -> None:
    goal = Goal("a", "client-1", crossing.now, 12.0, 8.5)
    crossing.probe.put(Keys("demo").goal("a"), encode(goal))
    crossing.step(20.0)
    assert crossing.agents["a"].goals_reached == 1
    assert crossing.edge.plans["a"].goals_reached == 1
    assert crossing.agents["a"].collisions_obstacle == 0


def test_malformed_payloads_are_counted_and_dropped(crossing: MemFleet) -> None:
    keys = Keys("demo")
    crossing.step(0.5)
    for key in (keys.pose("a"), keys.sightings("a"), keys.status("a"), keys.goal("a")):
        crossing.probe.put(key, b"\xc1 not msgpack")
    crossing.probe.put(keys.pose("a"), msgspec.msgpack.encode({"type": "pose", "robot_id": "b"}))
    crossing.probe.put(keys.goal("a"), encode(Goal("b", "x", 1, 1.0, 1.0)))  # id mismatch
    crossing.step(0.5)
    snap = crossing.edge.snapshot(crossing.now)
    assert snap["rejected_total"] >= 6
    assert set(snap["rejected"]) >= {"pose", "sightings", "status", "goal"}
    crossing.step(1.0)
    assert crossing.edge.registry.record("a").pose is not None  # still serving


def test_the_live_view_records_map_robots_routes_and_metrics(tmp_path: Path) -> None:
    from edge_server.rerun_view import RerunView
    from tests.support.recordings import read_rrd

    path = tmp_path / "edge.rrd"
    view = RerunView("save", path=path)
    fleet = MemFleet(load_scenario(DATA / "crossing.toml"), tasks=False, view=view)
    try:
        fleet.step(6.0)
    finally:
        fleet.close()
        view.close()
    rec = read_rrd(path)
    assert {"/world/map", "/world/robots/a", "/world/robots/b", "/world/routes/b"} <= set(rec)
    assert "/world/obstacles" in rec  # the crate a discovered
    assert any(e.startswith("/metrics/") for e in rec)


def test_lease_release_and_remaining_route_helpers() -> None:
    w = np.array([[0.0, 0.0], [0.3, 0.0], [8.0, 0.0], [9.0, 0.0]])
    points, released = split_at(w, 6.0)  # the released part ends exactly at the horizon
    assert points[:released].tolist() == [[0.0, 0.0], [0.3, 0.0], [6.0, 0.0]]
    assert points[released:].tolist() == [[8.0, 0.0], [9.0, 0.0]]
    assert split_at(w, 100.0)[1] == 4  # the goal is nearer than the horizon: all of it
    assert split_at(w, 0.3)[1] == 2  # a waypoint at the horizon is not doubled
    rest = remaining_route(w, (4.0, 0.5))
    assert rest[0].tolist() == [4.0, 0.0] and rest[-1].tolist() == [9.0, 0.0]
    line = Polyline(w)
    for xy in [(4.0, 0.5), (-1.0, 2.0), (8.7, -0.3), (12.0, 0.0)]:  # from a kept Polyline: the same route
        assert np.array_equal(remaining_route(w, xy, line=line), remaining_route(w, xy))


def test_a_route_is_projected_on_from_its_cached_polyline() -> None:
    w = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    line = Polyline(w)
    assert line.project((2.0, -1.0)) == pytest.approx((1.0, 2.0, 0))
    assert line.project((5.0, 2.0)) == pytest.approx((1.0, 6.0, 1))
    assert line.project((9.0, 9.0)) == polyline_project(w, (9.0, 9.0))
    assert Polyline(w[:1]).project((3.0, 4.0)) == (5.0, 0.0, 0)
    plan = RobotPlan("r1", 0.25)
    assert plan.polyline() is None
    plan.adopt(RouteDecision("r1", w, map_version=1))
    first = plan.polyline()
    assert first is not None and plan.polyline() is first  # made once per route
    plan.adopt(RouteDecision("r1", w[1:], map_version=1))
    again = plan.polyline()
    assert (
        again is not first and again is not None and again.project((4.0, 1.0)) == pytest.approx((0.0, 1.0, 0))
    )


def test_off_route_checks_agree_with_projecting_every_pose() -> None:
    """check_off_route skips the projection while a bound says the robot cannot be off its route: the
    requests it makes are exactly those of projecting every pose, also across a change of route."""
    cfg = RouteConfig()
    rng = np.random.default_rng(11)
    routes = [np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [1.0, 5.0]]), np.array([[6.0, 4.0], [0.0, 4.0]])]
    plan = RobotPlan("r1", 0.25, goal=Goal("r1", "g", 0, 1.0, 5.0))
    xy, skipped, requests = np.array([0.0, 0.0]), 0, 0
    for k in range(3000):
        if k % 1000 == 0:
            plan.adopt(RouteDecision("r1", routes[(k // 1000) % 2], map_version=1))
        assert plan.waypoints is not None
        xy = xy + rng.normal(0.0, 0.08, 2)
        if k % 250 == 0:
            xy = plan.waypoints[0] + rng.normal(0.0, 0.2, 2)  # back near the route
        pose = Pose("r1", k + 1, k, float(xy[0]), float(xy[1]), 0.0)
        expected = polyline_project(plan.waypoints, (pose.x_m, pose.y_m))[0] > cfg.off_route_m
        line = plan.polyline()
        assert line is not None
        calls: list[tuple[float, float]] = []
        project = line.project

        def counting(
            p: tuple[float, float],
            _project: Callable[[tuple[float, float]], tuple[float, float, int]] = project,
            _calls: list[tuple[float, float]] = calls,
        ) -> tuple[float, float, int]:
            _calls.append(p)
            return _project(p)

        line.project = counting  # type: ignore[method-assign]
        plan.take_request()
        plan.check_off_route(pose, cfg)
        del line.project
        assert (plan.pending is ReplanReason.OFF_ROUTE) == expected, k
        requests += expected
        skipped += not calls
    assert requests > 100 and skipped > 1000  # both sides were exercised, and most poses skipped the work


def test_a_repair_answers_the_sighting_even_with_a_goal_pending(crossing: MemFleet) -> None:
    """The quick A* detour carries the stamp of the sighting that blocked the route, not that of an older
    request still pending for the robot (a new goal's), and counts as sighting-caused."""
    from edge_server.routes import ReplanReason

    crate = load_scenario(DATA / "crossing.toml").hidden_obstacles[0]
    world = PlanningWorld(crossing.edge.scenario.grid, robot_radius_m=0.25, extra_obstacles=[crate])
    crossing.step(1.0)
    assert _routes_of(crossing, "b"), "b got no route"
    plan = crossing.edge.plans["b"]
    plan.request(ReplanReason.GOAL, 1)  # an old request, still pending
    sighting_ns = crossing.now - 20_000_000
    parts = crossing.edge.parts
    parts.sender.apply(parts.replanner.repair(["b"], world, crossing.now, sighting_ns), crossing.now)
    [route] = _routes_of(crossing, "b")
    assert route.cause_stamp_ns == sighting_ns
    assert plan.awaited_receipts.get(route.seq) == "sighting"
    assert world.path_valid(route.waypoints)  # the detour goes round the crate


def test_the_planner_waits_while_the_loop_reroutes(crossing: MemFleet) -> None:
    """While the loop checks and repairs routes after a map change, a planning tick's `give_way` blocks
    (the planner does not share the interpreter with the repair), and returns the seconds it waited."""
    import threading
    import time

    runner = crossing.edge.parts.planner_runner
    assert runner.give_way() == 0.0  # nothing urgent: no wait
    waited: list[float] = []
    with runner.urgent():
        worker = threading.Thread(target=lambda: waited.append(runner.give_way()))
        worker.start()
        time.sleep(0.15)
        assert worker.is_alive()  # still held
    worker.join(timeout=5)
    assert not worker.is_alive() and 0.1 <= waited[0] < 0.5


def test_one_map_change_repairs_every_route_it_blocks_in_one_pass(
    crossing: MemFleet, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The routes near a newly blocked area are checked in one exact call and every blocked one is
    repaired in one repair: each robot gets a detour clear of the new obstacle, answering the sighting;
    a change that no route passes near asks for nothing."""
    crate = load_scenario(DATA / "crossing.toml").hidden_obstacles[0]
    world = PlanningWorld(crossing.edge.scenario.grid, robot_radius_m=0.25, extra_obstacles=[crate])
    crossing.probe.put(Keys("demo").goal("a"), encode(Goal("a", "g-a", crossing.now, 22.0, 2.0)))
    crossing.step(1.5)
    plans = crossing.edge.plans
    for rid in ("a", "b"):  # both straight routes cross the crate's box (x 19-21, y 0.5-6.5)
        assert plans[rid].waypoints is not None and not world.path_valid(plans[rid].waypoints), rid
    _routes_of(crossing, "a")  # drain
    monkeypatch.setattr(crossing.edge.fusion, "planning_world", lambda radius_m: world)
    sighting_ns = crossing.now - 30_000_000
    version = crossing.edge.fusion.version
    calls: list[list[str]] = []
    replanner = crossing.edge.parts.replanner
    repair = replanner.repair
    monkeypatch.setattr(
        replanner, "repair", lambda ids, *a, **k: (calls.append(list(ids)), repair(ids, *a, **k))[1]
    )
    far = MapChange(version, (35.0, 9.0, 36.0, 10.0), sighting_ns)  # far from both routes
    crossing.edge.reroute(far, crossing.now)
    assert calls == [] and plans["a"].pending is None and plans["b"].pending is None
    full: list[list[str]] = []  # the robots that needed the full repair (no local detour)
    quick = replanner._quick
    monkeypatch.setattr(replanner, "_quick", lambda ids, *a: (full.append(list(ids)), quick(ids, *a))[1])
    crossing.edge.reroute(MapChange(version, (19.0, 0.5, 21.0, 6.5), sighting_ns), crossing.now)
    assert calls == [["a", "b"]]
    assert full == [[]]  # both got a local detour round the crate onto the rest of their routes
    routes = [decode(r.payload, expected=Route) for r in crossing.routes.drain()]
    assert sorted(r.robot_id for r in routes) == ["a", "b"]
    for route in routes:
        assert route.cause_stamp_ns == sighting_ns
        assert plans[route.robot_id].awaited_receipts.get(route.seq) == "sighting"
        assert world.path_valid(plans[route.robot_id].waypoints)  # the detour goes round the crate
        goal = plans[route.robot_id].goal
        assert goal is not None and plans[route.robot_id].waypoints[-1].tolist() == [goal.x_m, goal.y_m]


@pytest.mark.timeout(60)
def test_a_sighting_wakes_the_loop_before_its_period_ends() -> None:
    # the loop's period is 30 s here: a sighting handled within a few seconds was handled because it woke
    # the loop, not because the period ran out (the path from a sighting to a reroute does not wait it out)
    bus = MemoryBus()
    edge = EdgeServer(
        bus.transport(),
        load_scenario(DATA / "crossing.toml"),
        EdgeConfig(planning=PlanningConfig(iterations=60), tasks=False, periods=LoopPeriods(loop_s=30.0)),
    )
    probe = bus.transport()
    edge.start()
    try:
        keys = Keys("demo")
        token = probe.declare_token(keys.alive_robot("a"))  # a present robot with a pose: its evidence counts
        probe.put(keys.pose("a"), encode(Pose("a", 1, time.time_ns(), 17.0, 8.5, 0.0)))
        time.sleep(1.0)  # the first pass ran; the loop now waits out its period
        scans = edge.fusion.scans_integrated
        sighting = Sightings("a", 1, time.time_ns(), 17.0, 8.5, hits=[(19.5, 6.0)])
        probe.put(Keys("demo").sightings("a"), encode(sighting))
        deadline = time.monotonic() + 5.0
        while edge.fusion.scans_integrated == scans and time.monotonic() < deadline:
            time.sleep(0.02)
        assert edge.fusion.scans_integrated == scans + 1
    finally:
        edge.stop()
        token.close()
        probe.close()


def _may_raise_priority() -> bool:
    import os
    import threading

    ok: list[bool] = []

    def probe() -> None:  # a thread of its own: the test's thread keeps its policy
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            ok.append(True)
        except (OSError, AttributeError):
            ok.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join(5.0)
    return bool(ok and ok[0])


def test_the_loop_runs_at_its_real_time_priority(caplog: pytest.LogCaptureFixture) -> None:
    import os

    bus = MemoryBus()
    server = EdgeServer(bus.transport(), load_scenario(DATA / "crossing.toml"), EdgeConfig(loop_priority=3))
    with caplog.at_level("INFO", logger="edge_server.server"):
        server.start()
        try:
            deadline = time.monotonic() + 10.0
            while "the edge's loop" not in caplog.text and time.monotonic() < deadline:
                time.sleep(0.01)
            thread = server._thread
            assert thread is not None and thread.native_id is not None
            if _may_raise_priority():
                assert os.sched_getscheduler(thread.native_id) == os.SCHED_FIFO
                assert os.sched_getparam(thread.native_id).sched_priority == 3
                assert "the edge's loop at SCHED_FIFO priority 3" in caplog.text
            else:  # no CAP_SYS_NICE: said, and it serves at normal priority
                assert "cannot run the edge's loop under SCHED_FIFO 3" in caplog.text
        finally:
            server.stop()


def test_an_edge_loop_priority_at_or_above_the_network_threads_is_refused(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from edgefleet.cli import main

    assert main(["edge", "--loop-priority", "10", "--net-priority", "10"]) == 2
    assert "--loop-priority (10) must be below --net-priority (10)" in caplog.text


def test_a_ticks_problems_share_each_other_robots_timed_route(crossing: MemFleet) -> None:
    crossing.step(1.0)  # both robots seen, with their scenario routes
    replanner = crossing.edge.parts.replanner
    shared: dict[tuple[str, float], TimedPath] = {}
    pa = replanner.problem("a", (1.0, 1.0), (5.0, 5.0), shared=shared)
    pb = replanner.problem("b", (1.0, 1.0), (5.0, 5.0), shared=shared)
    alone = replanner.problem("a", (1.0, 1.0), (5.0, 5.0))
    [of_b], [of_a] = pa.avoid, pb.avoid  # each sees the other robot only
    assert len(of_b.waypoints) >= 2  # b's route from where it is, not only its spot
    assert set(shared) == {("b", of_b.radius_m), ("a", of_a.radius_m)}
    assert replanner.problem("a", (2.0, 2.0), (6.0, 6.0), shared=shared).avoid[0] is of_b  # built once
    [fresh] = alone.avoid  # and the same as built on its own
    assert fresh is not of_b
    assert np.array_equal(fresh.waypoints, of_b.waypoints) and fresh.radius_m == of_b.radius_m
    assert np.array_equal(fresh.knot_times_s(), of_b.knot_times_s())


def test_a_ticks_routes_planned_on_an_older_map_are_checked_again_on_the_current_one(
    crossing: MemFleet, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The map changed while a tick planned: its routes still valid on the new map are sent, one the new
    map blocks is not; that robot is planned again for the same request."""
    from edge_server.routes import ReplanReason

    crossing.probe.put(Keys("demo").goal("a"), encode(Goal("a", "g-a", crossing.now, 30.0, 9.0)))
    crossing.step(1.0)  # both robots have their routes: b's straight through the crate (not yet seen)
    parts, plans, now = crossing.edge.parts, crossing.edge.plans, crossing.now
    parts.planner_runner.wait(timeout_s=30)
    parts.sender.apply(parts.replanner.collect(now), now)  # a tick the last step left in flight
    for rid in ("a", "b"):
        plans[rid].request(ReplanReason.REFINE, 0)
    parts.replanner.start(now)
    parts.planner_runner.wait(timeout_s=30)
    crate = load_scenario(DATA / "crossing.toml").hidden_obstacles[0]
    world = PlanningWorld(crossing.edge.scenario.grid, robot_radius_m=0.25, extra_obstacles=[crate])
    monkeypatch.setattr(crossing.edge.fusion, "planning_world", lambda radius_m: world)
    monkeypatch.setattr(crossing.edge.fusion, "version", crossing.edge.fusion.version + 1)
    decisions = parts.replanner.collect(now)
    assert [d.robot_id for d in decisions] == ["a"]  # a's route to (30, 9) passes north of the crate
    assert world.path_valid(decisions[0].waypoints)
    assert plans["b"].pending is ReplanReason.REFINE  # b's went through the crate: planned again
    assert plans["a"].pending is None


def test_a_slow_reroute_is_logged_with_its_parts(
    crossing: MemFleet, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    import edge_server.replanning as replanning

    crossing.step(0.5)
    monkeypatch.setattr(replanning, "SLOW_REROUTE_MS", -1.0)  # every reroute counts as slow
    version = crossing.edge.fusion.version
    with caplog.at_level("INFO", logger="edge_server.replanning"):
        crossing.edge.reroute(MapChange(version, (35.0, 9.0, 36.0, 10.0), crossing.now), crossing.now)
    assert f"map v{version} rerouted in" in caplog.text and "0 blocked route(s) found in" in caplog.text
