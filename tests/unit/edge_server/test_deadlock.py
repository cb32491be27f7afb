"""Deadlock resolution (edge_server.deadlock): two robots head-on in an aisle one robot wide, on the
in-memory bus; and the refuge search on its own."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from edge_server.deadlock import DeadlockConfig, distance_to_polyline, nearest_refuge, with_stub
from edge_server.planning import PlanningWorld
from edge_server.routes import RELEASE_STUB_M, ReplanReason, RobotPlan, RouteConfig, RouteDecision
from edge_server.server import PlanningConfig
from shared.maps.scenario import Scenario, load_scenario
from shared.messages import Goal, Pose
from tests.support.memfleet import MemFleet
from tests.support.paths import DATA

AISLE = load_scenario(DATA / "aisle.toml")
TWO_AISLES = load_scenario(DATA / "two-aisles.toml")


def _fleet(enabled: bool, scenario: Scenario = AISLE) -> MemFleet:
    return MemFleet(
        scenario,
        tasks=False,
        planning=PlanningConfig(planner="visibility"),
        deadlock=DeadlockConfig(enabled=enabled),
    )


@pytest.fixture
def resolving() -> Iterator[MemFleet]:
    fleet = _fleet(True)
    yield fleet
    fleet.close()


def _drive(fleet: MemFleet, seconds: float) -> float:
    """Step until both robots arrived or `seconds` passed; the closest gap between their discs."""
    a, b = fleet.agents["a"], fleet.agents["b"]
    closest = math.inf
    for _ in range(int(seconds / 0.5)):
        fleet.step(0.5)
        closest = min(closest, math.dist((a.robot.x, a.robot.y), (b.robot.x, b.robot.y)) - 0.5)
        if a.goals_reached and b.goals_reached:
            break
    return closest


def test_head_on_in_an_aisle_one_robot_backs_out_and_both_arrive(resolving: MemFleet) -> None:
    closest = _drive(resolving, 150.0)
    a, b = resolving.agents["a"], resolving.agents["b"]
    assert a.goals_reached == 1 and b.goals_reached == 1
    resolver = resolving.edge.parts.deadlocks
    # b's goal is as old as a's: the smaller id has priority, b backs out, and a's passing ends its hold
    assert [(r.robot_id, r.kind, r.to_robot) for r in resolver.resolved] == [("b", "yield", "a")]
    assert resolver.counts["released"] == 1
    assert closest >= 0.3  # the safety distance held throughout, also while b backed out


def test_with_another_way_round_only_the_robot_without_priority_takes_it() -> None:
    fleet = _fleet(True, TWO_AISLES)
    try:
        closest = _drive(fleet, 150.0)
        a, b = fleet.agents["a"], fleet.agents["b"]
        assert a.goals_reached == 1 and b.goals_reached == 1
        resolver = fleet.edge.parts.deadlocks
        # one detour, b's through the other aisle: had both turned back they would meet again there
        assert [(r.robot_id, r.kind) for r in resolver.resolved] == [("b", "detour")]
        assert closest >= 0.3
    finally:
        fleet.close()


def test_without_resolution_the_aisle_stays_deadlocked() -> None:
    fleet = _fleet(False)
    try:
        _drive(fleet, 150.0)
        a, b = fleet.agents["a"], fleet.agents["b"]
        assert a.goals_reached == 0 and b.goals_reached == 0
        assert abs(a.robot.x - b.robot.x) < 3.0  # still facing each other in the aisle
        assert 6.0 < a.robot.x < 18.0
    finally:
        fleet.close()


def test_a_held_route_never_releases_its_stub() -> None:
    plan = RobotPlan("r", 0.25, goal=Goal("r", "g", 1, 10.0, 0.0))
    way = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 2.0]])
    held = with_stub(way)
    np.testing.assert_allclose(held[-1], [3.0, 2.0 - RELEASE_STUB_M])  # back on the last segment
    plan.adopt(RouteDecision("r", held, 1, hold_s=30.0), now_ns=0)
    msg = plan.route_message(held, now_ns=10**9, term=1, map_version=1, cfg=RouteConfig(), cause_ns=0)
    assert msg.released == len(msg.waypoints) - 1  # it holds at the refuge: it does not arrive
    for t in range(3, 45):  # holding still is not being blocked, till the hold runs out (30 s)
        plan.check_progress(Pose("r", t, t * 10**9, 3.0, 2.0, 0.0, 0.0, 0.0), t * 10**9, RouteConfig())
        assert (plan.pending is None) == (t < 30 + RouteConfig().blocked_s), t
    plan.adopt(RouteDecision("r", way, 1), now_ns=40 * 10**9)  # the next route is released as usual
    msg = plan.route_message(way, now_ns=41 * 10**9, term=1, map_version=1, cfg=RouteConfig(), cause_ns=0)
    assert msg.released == len(msg.waypoints)


def test_the_refuge_is_the_nearest_cell_clear_of_the_route() -> None:
    world = PlanningWorld(AISLE.grid, robot_radius_m=0.25)
    # the other robot comes along the aisle's centre line from the west room and goes on to the east one
    route = np.array([[2.5, 4.0], [21.5, 4.0]])
    refuge = nearest_refuge(world, (16.0, 4.0), route, clear_m=1.0, reach_m=30.0)
    assert refuge is not None and world.point_free(refuge)
    assert float(distance_to_polyline(np.array([refuge]), route)[0]) >= 1.0
    assert refuge[0] > 18.0  # out of the aisle's nearer (east) end, then off the centre line
    assert math.dist(refuge, (16.0, 4.0)) < 4.0
    assert nearest_refuge(world, (16.0, 4.0), route, clear_m=1.0, reach_m=2.0) is None  # out of reach
    # a route that ends 2 m short of the robot leaves it where it is
    short = np.array([[2.5, 4.0], [14.0, 4.0]])
    here = nearest_refuge(world, (16.0, 4.0), short, clear_m=1.0, reach_m=30.0)
    assert here is not None and math.dist(here, (16.0, 4.0)) < world.resolution_m
    # never in a lane (a robot holding there would block it): the nearest cell outside the box instead
    lane = (14.0, 3.0, 18.0, 5.0)
    out = nearest_refuge(world, (16.0, 4.0), short, clear_m=1.0, reach_m=30.0, keep_out=[lane])
    assert out is not None and world.point_free(out)
    assert not (lane[0] <= out[0] <= lane[2] and lane[1] <= out[1] <= lane[3])
    assert 1.5 < math.dist(out, (16.0, 4.0)) < 3.0


def test_distance_to_a_polyline() -> None:
    line = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    pts = np.array([[2.0, 1.0], [5.0, 2.0], [-3.0, -4.0], [4.0, 4.0]])
    np.testing.assert_allclose(distance_to_polyline(pts, line), [1.0, 1.0, 5.0, 0.0])
    np.testing.assert_allclose(
        distance_to_polyline(pts, line[:1]), [math.sqrt(5), math.sqrt(29), 5.0, math.sqrt(32)]
    )


@pytest.mark.parametrize("resolved", [False, True])
def test_a_tick_that_started_before_a_way_out_does_not_replace_it(
    resolving: MemFleet, resolved: bool
) -> None:
    resolving.step(3.0)
    edge, now = resolving.edge, resolving.now
    b = resolving.agents["b"]
    edge.plans["b"].request(ReplanReason.REFINE)
    edge.parts.replanner.start(now)  # a planning tick with b in it...
    back = np.array([[b.robot.x, b.robot.y], [b.robot.x + 1.0, b.robot.y]])
    # ... and, while it plans, a route for b: a way out of a deadlock, or any other route
    edge.parts.sender.apply([RouteDecision("b", back, edge.fusion.version, resolution=resolved)], now + 1)
    edge.wait_planning(30.0)
    routes_for_b = [d for d in edge.parts.replanner.collect(now + 2) if d.robot_id == "b"]
    assert (routes_for_b == []) == resolved
