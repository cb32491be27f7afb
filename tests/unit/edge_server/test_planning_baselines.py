"""The `apf` and `rrtstar` baselines on small synthetic maps: valid paths, clean failures, determinism."""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from edge_server.planning import (
    PlanBudget,
    PlanFailure,
    PlanningWorld,
    PlanProblem,
    PlanResult,
    make_planner,
    path_length,
)
from edge_server.planning import rrtstar as rrtstar_module
from edge_server.planning.clearance import FastValidator
from shared.maps.grid import OCCUPIED, OccupancyGrid

requires_ompl = pytest.mark.skipif(
    not rrtstar_module.RRTStarPlanner.available(),
    reason="OMPL is an optional extra and is not installed (pip install 'ompl>=2')",
)


def make_world(
    width: int, height: int, boxes: list[tuple[int, int, int, int]], *, radius_m: float = 0.0
) -> PlanningWorld:
    """A 1 m grid of `width` x `height` cells; each box (col0, row0, col1, row1), half-open, is occupied."""
    occ = np.zeros((height, width), dtype=np.int8)
    for c0, r0, c1, r1 in boxes:
        occ[r0:r1, c0:c1] = OCCUPIED
    return PlanningWorld(OccupancyGrid(occ), robot_radius_m=radius_m)


BOX = (12, 6, 18, 14)  # x in [12, 18], y in [6, 14]
BOX_START, BOX_GOAL = (5.0, 9.3), (25.0, 10.0)
# the any-angle optimum passes under the box, through its corners (12, 6) and (18, 6)
BOX_OPTIMUM_M = math.dist(BOX_START, (12, 6)) + 6.0 + math.dist((18, 6), BOX_GOAL)
# a U open to the left (away from the goal): back wall x in [15, 16], arms y in [5, 6] and [14, 15]
U_TRAP = [(15, 5, 16, 15), (8, 5, 15, 6), (8, 14, 15, 15)]
U_START, U_GOAL = (13.0, 10.0), (25.0, 10.0)


def assert_valid(world: PlanningWorld, result: PlanResult, problem: PlanProblem) -> None:
    assert result.ok, result.failure
    assert world.path_valid(result.waypoints)
    np.testing.assert_allclose(result.waypoints[0], problem.start)
    np.testing.assert_allclose(result.waypoints[-1], problem.goal)
    assert result.length_m == pytest.approx(path_length(result.waypoints))


# ---- apf ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("start, goal", [((3.5, 10.5), (16.5, 10.5)), ((4.0, 4.0), (15.0, 14.0))])
def test_apf_goes_straight_on_an_empty_map(start: tuple[float, float], goal: tuple[float, float]) -> None:
    world = make_world(20, 20, [])
    problem = PlanProblem(start, goal)
    (result,) = make_planner("apf").plan(world, [problem])
    assert_valid(world, result, problem)
    assert result.length_m == pytest.approx(math.dist(start, goal), rel=1e-9)
    assert len(result.waypoints) == 2
    assert result.info["escapes"] == 0


@pytest.mark.parametrize("radius_m", [0.0, 0.4])
def test_apf_goes_around_a_box(radius_m: float) -> None:
    world = make_world(30, 20, [BOX], radius_m=radius_m)
    problem = PlanProblem(BOX_START, BOX_GOAL)
    (result,) = make_planner("apf").plan(world, [problem], seed=1)
    assert_valid(world, result, problem)
    assert BOX_OPTIMUM_M <= result.length_m <= 1.3 * BOX_OPTIMUM_M


def test_apf_u_trap_escapes_or_fails_cleanly() -> None:
    world = make_world(30, 20, U_TRAP)
    problem = PlanProblem(U_START, U_GOAL)
    planner = make_planner("apf")
    escaped = []
    for seed in range(4):
        (result,) = planner.plan(world, [problem], budget=PlanBudget(max_iterations=4000), seed=seed)
        if result.ok:
            assert_valid(world, result, problem)
            assert result.info["escapes"] >= 1  # plain descent stops at the back wall
        else:
            assert result.failure in (PlanFailure.NO_PATH, PlanFailure.INVALID_PATH)
            assert len(result.waypoints) == 0 and result.length_m == math.inf
        escaped.append(result.ok)
    assert any(escaped)  # filling the minima and walking gets out of this trap


def test_apf_plain_descent_is_trapped_without_escapes() -> None:
    world = make_world(30, 20, U_TRAP)
    (result,) = make_planner("apf", max_walk_steps=0, walk_steps=0).plan(
        world, [PlanProblem(U_START, U_GOAL)], budget=PlanBudget(max_iterations=500)
    )
    assert not result.ok
    assert result.failure is PlanFailure.NO_PATH
    assert result.info["final_distance_m"] > 5


def test_apf_is_deterministic_for_a_seed() -> None:
    world = make_world(30, 20, U_TRAP)
    problems = [PlanProblem(U_START, U_GOAL), PlanProblem(BOX_START, (27.0, 3.0))]
    budget = PlanBudget(max_iterations=3000)
    first = make_planner("apf").plan(world, problems, budget=budget, seed=7)
    again = make_planner("apf").plan(world, problems, budget=budget, seed=7)
    for a, b in zip(first, again, strict=True):
        assert (a.ok, a.failure, a.iterations) == (b.ok, b.failure, b.iterations)
        np.testing.assert_array_equal(a.waypoints, b.waypoints)


def test_apf_budget_and_endpoint_failures() -> None:
    world = make_world(30, 20, [BOX])
    planner = make_planner("apf")
    problem = PlanProblem(BOX_START, BOX_GOAL)
    (timeout,) = planner.plan(world, [problem], budget=PlanBudget(time_budget_s=0.0))
    (cancelled,) = planner.plan(world, [problem], budget=PlanBudget(cancel=lambda: True))
    (blocked,) = planner.plan(world, [PlanProblem((15.0, 10.0), BOX_GOAL)])
    assert timeout.failure is PlanFailure.TIMEOUT
    assert cancelled.failure is PlanFailure.CANCELLED
    assert blocked.failure is PlanFailure.START_BLOCKED


# ---- the validator front end both use -----------------------------------------------------------------
@pytest.mark.parametrize("radius_m", [0.0, 0.3])
def test_fast_validator_answers_as_the_exact_validators(radius_m: float) -> None:
    # walls, a diagonal pinch (cells (20, 10) and (21, 11) touch at a corner) and the map border
    world = make_world(30, 20, [BOX, (4, 2, 6, 9), (20, 10, 21, 11), (21, 11, 22, 12)], radius_m=radius_m)
    fast = FastValidator(world)
    rng = np.random.default_rng(5)
    pts = rng.uniform(-0.5, [30.5, 20.5], (3000, 2))
    pts[:600] = np.round(pts[:600])  # lattice points: corners, the pinch
    pts[600:1200, 0] = np.round(pts[600:1200, 0])  # on grid lines
    ends = pts + rng.normal(0.0, 2.0, pts.shape)
    ends[:400] = np.round(ends[:400])
    ends[1200:1500] = pts[1200:1500] + np.array([3.0, 0.0])  # axis-parallel
    np.testing.assert_array_equal(fast.points_free(pts), world.points_free(pts))
    exact = world.segments_free(pts, ends)
    np.testing.assert_array_equal(fast.segments_free(pts, ends), exact)
    single = [fast.segment_free(*a, *b) for a, b in zip(pts[:1500], ends[:1500], strict=True)]
    np.testing.assert_array_equal(single, exact[:1500])
    assert [fast.point_free(*p) for p in pts[:500]] == list(world.points_free(pts[:500]))
    assert fast.exact_calls < 0.5 * (len(pts) + len(ends) + 2000)  # the bounds decide most queries


# ---- rrtstar -----------------------------------------------------------------------------------------
@pytest.fixture
def without_ompl(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Hide the `ompl` package, as if the optional extra were not installed."""
    monkeypatch.setitem(sys.modules, "ompl", None)  # makes `import ompl` raise ImportError
    rrtstar_module.load_ompl.cache_clear()
    yield
    rrtstar_module.load_ompl.cache_clear()


@pytest.mark.usefixtures("without_ompl")
def test_rrtstar_without_ompl_is_unavailable(caplog: pytest.LogCaptureFixture) -> None:
    planner = make_planner("rrtstar")
    world = make_world(30, 20, [BOX])
    problems = [PlanProblem(BOX_START, BOX_GOAL)] * 2
    with caplog.at_level(logging.WARNING, logger=rrtstar_module.__name__):
        results = planner.plan(world, problems)
        results += planner.plan(world, problems)
    assert [r.failure for r in results] == [PlanFailure.UNAVAILABLE] * 4
    assert all("pip install" in r.info["reason"] for r in results)
    assert sum("not installed" in rec.getMessage() for rec in caplog.records) == 1  # logged once


@requires_ompl
@pytest.mark.parametrize("radius_m", [0.0, 0.4])
def test_rrtstar_goes_around_a_box(radius_m: float) -> None:
    world = make_world(30, 20, [BOX], radius_m=radius_m)
    problem = PlanProblem(BOX_START, BOX_GOAL)
    (result,) = make_planner("rrtstar").plan(world, [problem], budget=PlanBudget(max_iterations=3000))
    assert_valid(world, result, problem)
    assert BOX_OPTIMUM_M - 1e-9 <= result.length_m <= 1.3 * BOX_OPTIMUM_M
    assert result.info["simplified"]
    assert result.length_m <= result.info["raw_length_m"] + 1e-9


@requires_ompl
def test_rrtstar_is_deterministic_with_an_iteration_budget() -> None:
    world = make_world(30, 20, U_TRAP)
    problems = [PlanProblem(U_START, U_GOAL), PlanProblem(BOX_START, BOX_GOAL)]
    budget = PlanBudget(max_iterations=1500)
    first = make_planner("rrtstar").plan(world, problems, budget=budget, seed=3)
    again = make_planner("rrtstar").plan(world, problems, budget=budget, seed=3)
    for problem, a, b in zip(problems, first, again, strict=True):
        assert_valid(world, a, problem)
        np.testing.assert_array_equal(a.waypoints, b.waypoints)


@requires_ompl
def test_rrtstar_reports_no_path_and_cancel() -> None:
    walled = make_world(30, 20, [(14, 0, 16, 20)])  # a wall across the map
    planner = make_planner("rrtstar")
    (no_path,) = planner.plan(
        walled, [PlanProblem((5.0, 10.0), (25.0, 10.0))], budget=PlanBudget(max_iterations=300)
    )
    (timeout,) = planner.plan(
        walled, [PlanProblem((5.0, 10.0), (25.0, 10.0))], budget=PlanBudget(time_budget_s=0.05)
    )
    calls = iter([False, False])  # not cancelled before the problem starts, then cancelled while planning
    (cancelled,) = planner.plan(
        walled, [PlanProblem((5.0, 10.0), (25.0, 10.0))], budget=PlanBudget(cancel=lambda: next(calls, True))
    )
    assert no_path.failure is PlanFailure.NO_PATH
    assert timeout.failure is PlanFailure.TIMEOUT
    assert cancelled.failure is PlanFailure.CANCELLED


@requires_ompl
def test_rrtstar_routes_ompl_output_to_logging(
    caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]
) -> None:
    world = make_world(30, 20, [BOX])
    with caplog.at_level(logging.DEBUG, logger=rrtstar_module.__name__):
        make_planner("rrtstar").plan(
            world, [PlanProblem(BOX_START, BOX_GOAL)], budget=PlanBudget(max_iterations=200)
        )
    out, err = capfd.readouterr()
    assert "RRTstar" not in out + err  # OMPL's console output is not printed ...
    assert any(
        "OMPL: " in r.getMessage() and "RRTstar" in r.getMessage() for r in caplog.records
    )  # ... but logged
    assert not [
        r for r in caplog.records if r.levelno >= logging.WARNING
    ]  # the per-problem reseed is expected
