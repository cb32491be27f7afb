"""`tiered`: the exact shortest path where it keeps apart from the other robots in time, `sa` only where
it does not."""

from __future__ import annotations

import numpy as np
import pytest

from edge_server.planning import PlanBudget, PlanningWorld, PlanProblem, make_planner
from edge_server.planning.separation import TimedPath, conflicts
from edge_server.planning.tiered import TieredPlanner
from shared.maps.grid import OccupancyGrid

# robot 1 drives (1, 6) -> (11, 6) at 0.5 m/s: it is at the crossing (6, 6) at t = 10 s
ROUTE_1 = TimedPath(np.array([[1.0, 6.0], [11.0, 6.0]]), speed_mps=0.5, radius_m=1.0)
# the same route 60 s later: long gone when the crossing robot passes
LATE = TimedPath(ROUTE_1.waypoints, speed_mps=0.5, start_s=60.0, radius_m=1.0)
OPEN = PlanningWorld(OccupancyGrid(np.zeros((12, 12), dtype=np.int8)))


def test_a_shortest_path_that_keeps_apart_is_final() -> None:
    clear = PlanProblem((6.0, 1.0), (6.0, 11.0), avoid=(LATE,), speed_mps=0.5)
    alone = PlanProblem((2.0, 1.0), (2.0, 11.0))
    got = make_planner("tiered").plan(OPEN, [clear, alone])
    exact = make_planner("visibility").plan(OPEN, [clear, alone])
    for g, e in zip(got, exact, strict=True):
        assert g.ok and g.info["source"] == "visibility" and g.info["separation_conflicts"] == 0
        np.testing.assert_array_equal(g.waypoints, e.waypoints)
        assert g.info["batch_size"] == 2 and g.info["refined_in_batch"] == 0


def test_a_conflicting_shortest_path_is_annealed_apart() -> None:
    crossing = PlanProblem((6.0, 1.0), (6.0, 11.0), avoid=(ROUTE_1,), speed_mps=0.5)
    alone = PlanProblem((2.0, 1.0), (2.0, 11.0))
    exact = make_planner("visibility").plan(OPEN, [crossing])[0]
    assert conflicts(exact.waypoints, [ROUTE_1], speed_mps=0.5) > 0  # the straight line meets robot 1
    tiered = make_planner("tiered")
    got, plain = tiered.plan(OPEN, [crossing, alone], seed=3)
    assert got.ok and got.info["source"] == "sa" and OPEN.path_valid(got.waypoints)
    assert got.info["separation_conflicts"] == 0
    assert conflicts(got.waypoints, [ROUTE_1], speed_mps=0.5) == 0
    assert got.length_m > exact.length_m  # the detour is the price of the separation
    assert plain.info["source"] == "visibility"  # only the conflicting problem was annealed
    assert got.info["refined_in_batch"] == 1


class _Recording:
    """A refining planner that records what it is given and finds nothing."""

    name = "recording"

    def __init__(self) -> None:
        self.calls: list[tuple[list[PlanProblem], list[list[np.ndarray]] | None, PlanBudget]] = []

    def plan_from(self, world, problems, initial, *, budget, seed):  # type: ignore[no-untyped-def]
        self.calls.append((list(problems), None if initial is None else [list(p) for p in initial], budget))
        from edge_server.planning.base import PlanFailure, PlanResult

        return [PlanResult.failed(PlanFailure.TIMEOUT) for _ in problems]

    def plan(self, world, problems, *, budget, seed):  # type: ignore[no-untyped-def]
        return self.plan_from(world, problems, None, budget=budget, seed=seed)


def test_the_refinement_starts_from_the_fast_path_within_its_share_of_the_fast_time() -> None:
    crossing = PlanProblem((6.0, 1.0), (6.0, 11.0), avoid=(ROUTE_1,), speed_mps=0.5)
    alone = PlanProblem((2.0, 1.0), (2.0, 11.0))
    tiered = TieredPlanner(refine_share=0.5, refine_from_fast=True)
    recorder = _Recording()
    tiered.refine = recorder  # type: ignore[assignment]
    got, plain = tiered.plan(OPEN, [crossing, alone])
    assert plain.info["source"] == "visibility"
    assert plain.info["refine_budget_s"] == got.info["refine_budget_s"]
    [(problems, initial, budget)] = recorder.calls
    assert problems[0].goal == crossing.goal and len(problems) == 1  # only the conflicting one
    assert initial is not None and len(initial) == 1 and len(initial[0]) == 1
    np.testing.assert_array_equal(initial[0][0], got.waypoints)  # the fast path, kept when none is found
    assert got.info["source"] == "visibility" and got.info["separation_conflicts"] > 0
    fast_s = got.info["fast_time_s"]
    assert 0 < fast_s <= got.info["batch_time_s"]
    assert budget.time_budget_s == got.info["refine_budget_s"] == pytest.approx(0.5 * fast_s)
    with pytest.raises(ValueError, match="refine_share"):
        TieredPlanner(refine_share=-1.0)
    default, plain_recorder = TieredPlanner(), _Recording()
    default.refine = plain_recorder  # type: ignore[assignment]
    got = default.plan(OPEN, [crossing])[0]
    [(_, initial, budget)] = plain_recorder.calls
    assert initial is None  # by default the refiner searches its own initial paths, within its 0.3 s
    assert got.info["refine_budget_s"] == budget.time_budget_s == default.refine_budget_s


def test_a_refinement_with_no_time_keeps_the_shortest_path() -> None:
    crossing = PlanProblem((6.0, 1.0), (6.0, 11.0), avoid=(ROUTE_1,), speed_mps=0.5)
    got = make_planner("tiered").plan(OPEN, [crossing], budget=PlanBudget(cancel=lambda: True))[0]
    assert not got.ok  # cancelled before the fast planner: it says so, nothing is made up
    polls = iter([False])  # the fast planner's one poll passes; the tick is cancelled after it
    late = PlanBudget(cancel=lambda: next(polls, True))
    keep = make_planner("tiered").plan(OPEN, [crossing], budget=late)[0]
    assert keep.ok and keep.info["source"] == "visibility" and keep.info["separation_conflicts"] > 0


def test_it_cannot_tier_itself() -> None:
    with pytest.raises(ValueError, match="tier itself"):
        make_planner("tiered", refine="tiered")


def test_the_fast_path_keeps_its_clearance_from_corners_where_it_can() -> None:
    room = np.zeros((8, 12), dtype=np.int8)
    room[2:6, 5:7] = 100  # a 2 x 4 box in the way
    world = PlanningWorld(OccupancyGrid(room), robot_radius_m=0.25)
    problem = PlanProblem((1.0, 4.0), (11.0, 4.0))
    exact = make_planner("visibility").plan(world, [problem])[0]
    got = make_planner("tiered", clearance_m=0.2).plan(world, [problem])[0]
    assert got.ok and world.path_valid(got.waypoints)
    # the exact path grazes the box's corners at the radius; the tiered one keeps 0.2 m more
    assert not PlanningWorld(OccupancyGrid(room), robot_radius_m=0.44).path_valid(exact.waypoints)
    assert PlanningWorld(OccupancyGrid(room), robot_radius_m=0.44).path_valid(got.waypoints)
    assert exact.length_m < got.length_m < 1.05 * exact.length_m
    # a passage only the robot itself fits: the plain world's path, not none
    corridor = np.ones((5, 12), dtype=np.int8) * 100
    corridor[2, 1:11] = 0  # one cell (1 m) wide
    narrow = PlanningWorld(OccupancyGrid(corridor), robot_radius_m=0.25)
    squeeze = make_planner("tiered", clearance_m=0.3).plan(narrow, [PlanProblem((1.5, 2.5), (10.5, 2.5))])[0]
    assert squeeze.ok and narrow.path_valid(squeeze.waypoints)


def test_a_new_map_version_shares_the_clearance_tables_of_its_base_map() -> None:
    from shared.geometry import Circle

    tiered = make_planner("tiered")
    assert isinstance(tiered, TieredPlanner)
    v1 = OPEN.with_obstacles([Circle(6.0, 6.0, 0.5)])
    v2 = OPEN.with_obstacles([Circle(6.0, 6.0, 0.5), Circle(3.0, 3.0, 0.5)])
    w1, w2 = tiered.with_clearance(v1), tiered.with_clearance(v2)
    assert w1.base is w2.base and w1.base is not None and w1.base.grid is OPEN.grid
    assert w2.robot_radius_m == pytest.approx(OPEN.robot_radius_m + tiered.clearance_m)
    assert tiered.with_clearance(v2) is w2  # the same world again: the same answer
    assert tiered.with_clearance(v1) is w1  # and a world planned on just before (a lane group's)
    got = tiered.plan(v2, [PlanProblem((1.0, 6.0), (11.0, 6.0))])[0]
    assert got.ok and v2.path_valid(got.waypoints)
    from edge_server.deadlock import distance_to_polyline

    # round the new circle with the clearance: its radius, the robot's (0 here) and 0.15 m
    gap = float(distance_to_polyline(np.array([[6.0, 6.0]]), got.waypoints)[0])
    assert gap >= 0.5 + tiered.clearance_m - 1e-6
