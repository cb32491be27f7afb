"""One-way lanes (shared.maps.lanes, edge_server.planning.lanes): the narrow hall's door is two lanes, keep
right. Every planner the edge uses keeps to them, in the loop's process and in the planner's worker
process, and a robot already standing in a lane closed to its route still gets one out."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterator

import numpy as np
import pytest

from edge_server.planner_worker import PlannerWorker
from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from edge_server.planning.lanes import LanePlanner, lane_planner
from shared.maps.lanes import Lane, closed_lanes
from shared.maps.scenario import Scenario, ScenarioRobot, load_scenario
from tests.support.paths import ROOT

DOOR_X = 30.0  # the wall's middle; the door spans y 19-21, its lanes meet at y 20
EAST = PlanProblem((24.0, 20.0), (36.0, 20.0))
WEST = PlanProblem((36.0, 20.0), (24.0, 20.0))


@pytest.fixture(scope="module")
def narrow() -> Scenario:
    return load_scenario(ROOT / "scenarios" / "warehouse-narrow.toml")


@pytest.fixture(scope="module")
def world(narrow: Scenario) -> PlanningWorld:
    return PlanningWorld(narrow.grid, robot_radius_m=0.25)


def crossing_y(waypoints: np.ndarray) -> float:
    """Where the path crosses x = DOOR_X (it must, once)."""
    for (x0, y0), (x1, y1) in itertools.pairwise(waypoints):
        if (x0 - DOOR_X) * (x1 - DOOR_X) <= 0 and x0 != x1:
            return float(y0 + (DOOR_X - x0) / (x1 - x0) * (y1 - y0))
    raise AssertionError(f"the path does not cross x = {DOOR_X}: {waypoints}")


def test_the_rule_closes_a_lane_to_routes_against_it_unless_they_start_or_end_in_it() -> None:
    east = Lane("e", (29.0, 19.0, 31.0, 20.0), (2.0, 0.0))
    assert east.direction == (1.0, 0.0)  # normalised
    assert not east.closed_to((24.0, 20.0), (36.0, 20.0), 0.25)  # with it
    assert east.closed_to((36.0, 20.0), (24.0, 20.0), 0.25)  # against it
    assert not east.closed_to((30.0, 19.5), (24.0, 20.0), 0.25)  # standing in it: may leave
    assert not east.closed_to((36.0, 20.0), (30.0, 19.6), 0.25)  # ending in it
    assert not east.closed_to((30.0, 10.0), (30.0, 30.0), 0.25)  # across it, neither way
    assert closed_lanes((east,), (36.0, 20.0), (24.0, 20.0), 0.25) == (0,)
    with pytest.raises(ValueError, match="direction must not be zero"):
        Lane("z", (0.0, 0.0, 1.0, 1.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="must exceed min"):
        Lane("b", (1.0, 0.0, 0.0, 1.0), (1.0, 0.0))


@pytest.mark.parametrize("name", ["visibility", "tiered", "repair", "astar"])
def test_each_way_keeps_right_through_the_door(name: str, narrow: Scenario, world: PlanningWorld) -> None:
    plain = make_planner(name).plan(world, [EAST, WEST])
    both = [crossing_y(r.waypoints) for r in plain]
    assert all(19.0 < y < 21.0 for y in both)
    assert both[0] == pytest.approx(both[1], abs=0.3)  # without lanes both take the door's middle
    planner = lane_planner(name, narrow.lanes)
    assert isinstance(planner, LanePlanner)
    east, west = planner.plan(world, [EAST, WEST])  # one batch, results in order
    assert east.ok and west.ok
    assert 19.0 < crossing_y(east.waypoints) < 20.0  # the south half, eastbound
    assert 20.0 < crossing_y(west.waypoints) < 21.0  # the north half, westbound
    assert world.path_valid(east.waypoints) and world.path_valid(west.waypoints)


def test_a_robot_standing_in_the_wrong_lane_gets_a_route_out(narrow: Scenario, world: PlanningWorld) -> None:
    planner = lane_planner("tiered", narrow.lanes)
    (res,) = planner.plan(world, [PlanProblem((30.0, 19.5), (24.0, 20.0))])  # westbound, in door-east
    assert res.ok and world.path_valid(res.waypoints)


def test_no_lanes_is_the_planner_itself() -> None:
    assert not isinstance(lane_planner("visibility"), LanePlanner)


@pytest.fixture(scope="module")
def worker(narrow: Scenario) -> Iterator[PlannerWorker]:
    w = PlannerWorker("visibility", narrow.grid, nice=5, threads=1, lanes=narrow.lanes)
    try:
        yield w
    finally:
        w.shutdown()


def test_the_planner_process_keeps_to_the_lanes(worker: PlannerWorker, world: PlanningWorld) -> None:
    tick = worker.submit(world, 1, [EAST, WEST], max_iterations=None, time_budget_s=None, seed=0)
    east, west = tick.result(timeout=60.0)
    assert 19.0 < crossing_y(east.waypoints) < 20.0 < crossing_y(west.waypoints) < 21.0


@pytest.mark.parametrize("lanes", [True, False])
def test_the_edge_routes_its_robots_by_the_lanes(narrow: Scenario, lanes: bool) -> None:
    from tests.support.memfleet import MemFleet

    # r1 comes down the cross aisle north of the door and goes up the other: its shortest way takes the
    # door's north half, which is westbound only
    r1 = ScenarioRobot("r1", (27.75, 30.0, -1.5707963), goal=(32.25, 30.0))
    scenario = dataclasses.replace(narrow, robots=(r1,), lanes=narrow.lanes if lanes else ())
    fleet = MemFleet(scenario, robots=["r1"])
    try:
        fleet.step(2.0)
        routes = fleet.routes_for("r1")
    finally:
        fleet.close()
    assert routes  # the quick route for its goal, then the planning tick's
    for route in routes:
        waypoints = np.array(route.waypoints, dtype=float)
        assert waypoints[0][0] < DOOR_X < waypoints[-1][0]
        y = crossing_y(waypoints)
        assert (19.0 < y < 20.0) if lanes else (20.0 < y < 21.0)
