"""The reference planners: `visibility` (exact any-angle optimum), `astar` (8-connected optimum) and
`thetastar`, against hand-solved maps, the MovingAI scenarios and brute force."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from edge_server.planning import (
    PlanBudget,
    PlanFailure,
    PlanningWorld,
    PlanProblem,
    PlanResult,
    make_planner,
)
from edge_server.planning.gridsearch import grid_path, grid_paths
from edge_server.planning.validate import GridValidator
from shared.geometry import Circle
from shared.maps import ScenProblem, load_movingai_map, load_movingai_scen
from shared.maps.grid import OCCUPIED, OccupancyGrid
from tests.support.paths import MOVINGAI as MAPS
from tests.support.paths import needs_maps

MAP_NAMES = [
    "random-32-32-10",
    "room-32-32-4",
    "warehouse-10-20-10-2-1",
    "warehouse-10-20-10-2-2",
    "warehouse-20-40-10-2-2",
]
PLANNERS = ("visibility", "thetastar", "astar")


def _world(blocked: list[tuple[int, int]], width: int, height: int) -> PlanningWorld:
    """A 1 m grid with the listed (col, row) cells blocked; cell (c, r) is [c, c+1] x [r, r+1]."""
    occ = np.zeros((height, width), dtype=np.int8)
    for c, r in blocked:
        occ[r, c] = OCCUPIED
    return PlanningWorld(OccupancyGrid(occ))


def _solve(
    name: str, world: PlanningWorld, start: tuple[float, float], goal: tuple[float, float]
) -> PlanResult:
    return make_planner(name).plan(world, [PlanProblem(start, goal)])[0]


def _length(world: PlanningWorld, start: tuple[float, float], goal: tuple[float, float]) -> float:
    r = _solve("visibility", world, start, goal)
    assert r.ok, r.failure
    assert world.path_valid(r.waypoints)
    return r.length_m


# ---- hand-solved cases --------------------------------------------------------------------------
def test_empty_map_is_a_straight_line() -> None:
    world = _world([], 10, 6)
    s, g = (0.5, 0.5), (9.5, 5.5)
    assert _length(world, s, g) == pytest.approx(math.hypot(9, 5))
    assert _solve("thetastar", world, s, g).length_m == pytest.approx(math.hypot(9, 5))
    assert _solve("astar", world, s, g).length_m == pytest.approx(5 * math.sqrt(2) + 4)


def test_one_square_between_start_and_goal_is_passed_via_two_corners() -> None:
    square = [(c, r) for c in range(2, 5) for r in range(1, 4)]  # [2, 5] x [1, 4]
    world = _world(square, 7, 5)
    r = _solve("visibility", world, (0.5, 2.5), (6.5, 2.5))
    assert r.length_m == pytest.approx(3 + 3 * math.sqrt(2))  # (2, 1) -> (5, 1) or (2, 4) -> (5, 4)
    assert len(r.waypoints) == 4


def test_a_wall_with_a_gap() -> None:
    wall = [(4, r) for r in range(9) if r != 7]
    world = _world(wall, 9, 9)
    # through the gap's lower corners (4, 7) and (5, 7), sliding along the wall's top edge between them
    assert _length(world, (1.5, 1.5), (7.5, 1.5)) == pytest.approx(2 * math.hypot(2.5, 5.5) + 1)


def test_a_u_shaped_trap() -> None:
    u = [(c, 2) for c in range(2, 7)] + [(c, r) for c in (2, 6) for r in range(3, 7)]
    world = _world(u, 9, 9)
    # out over the left wall's top (3, 7) -> (2, 7), down its outside to (2, 2), then to the goal
    want = math.hypot(1.5, 3.5) + 1 + 5 + math.hypot(2.5, 1.5)
    assert _length(world, (4.5, 3.5), (4.5, 0.5)) == pytest.approx(want)


def test_a_diagonal_pinch_blocks_the_direct_route() -> None:
    world = _world([(2, 2), (3, 3)], 6, 6)  # the two cells touch only at (3, 3)
    s, g = (1.5, 4.5), (4.5, 1.5)  # the straight line passes exactly through (3, 3)
    assert not world.segments_free([s], [g])[0]
    assert _length(world, s, g) == pytest.approx(2 * math.hypot(0.5, 2.5))  # around either cell
    assert _solve("astar", world, s, g).length_m > 3 * math.sqrt(2) + 1e-9  # no diagonal squeeze either


@pytest.mark.parametrize("planner", PLANNERS)
def test_an_enclosed_goal_has_no_path(planner: str) -> None:
    ring = [(c, r) for c in range(4, 7) for r in range(4, 7) if (c, r) != (5, 5)]
    assert _solve(planner, _world(ring, 7, 7), (0.5, 0.5), (5.5, 5.5)).failure == PlanFailure.NO_PATH
    diamond = [(2, 3), (3, 4), (4, 3), (3, 2)]  # closed only by the pinch rule at the centre's corners
    assert _solve(planner, _world(diamond, 7, 7), (0.5, 0.5), (3.5, 3.5)).failure == PlanFailure.NO_PATH


@pytest.mark.parametrize("planner", PLANNERS)
def test_blocked_endpoints(planner: str) -> None:
    world = _world([(2, 2)], 5, 5)
    assert _solve(planner, world, (2.5, 2.5), (0.5, 0.5)).failure == PlanFailure.START_BLOCKED
    assert _solve(planner, world, (0.5, 0.5), (2.5, 2.5)).failure == PlanFailure.GOAL_BLOCKED
    assert _solve(planner, world, (-1.0, 0.5), (0.5, 0.5)).failure == PlanFailure.START_BLOCKED


def test_budget_and_cancel() -> None:
    world = _world([(c, 5) for c in range(1, 10)], 11, 11)
    problem = [PlanProblem((5.5, 0.5), (5.5, 10.5))]
    for name in ("visibility", "thetastar"):
        r = make_planner(name).plan(world, problem, budget=PlanBudget(max_iterations=1))[0]
        assert r.failure == PlanFailure.TIMEOUT
        r = make_planner(name).plan(world, problem, budget=PlanBudget(time_budget_s=0.0))[0]
        assert r.failure == PlanFailure.TIMEOUT
        r = make_planner(name).plan(world, problem, budget=PlanBudget(cancel=lambda: True))[0]
        assert r.failure == PlanFailure.CANCELLED
    assert make_planner("astar").plan(world, problem, budget=PlanBudget(cancel=lambda: True))[0].failure == (
        PlanFailure.CANCELLED
    )


def test_exact_against_brute_force_over_all_lattice_points() -> None:
    """Shortest paths over every free lattice point (no pruning) equal the corner graph with pruning."""
    rng = np.random.default_rng(3)
    planner = make_planner("visibility")
    for _ in range(25):
        h, w = (int(v) for v in rng.integers(4, 11, 2))
        b = rng.random((h, w)) < rng.uniform(0.1, 0.45)
        world = PlanningWorld(
            OccupancyGrid((b * OCCUPIED).astype(np.int8), resolution_m=0.5, origin_x_m=-1.0)
        )
        free = np.argwhere(~b)
        if len(free) < 2:
            continue
        kk, mm = np.meshgrid(np.arange(w + 1), np.arange(h + 1))
        lattice = np.stack([kk.ravel(), mm.ravel()], 1) * 0.5 + world.origin
        v = GridValidator(b, 0.5, world.origin)
        for _ in range(3):
            (r0, c0), (r1, c1) = free[rng.integers(0, len(free), 2)]
            s = world.origin + (np.array([c0, r0]) + rng.uniform(0.1, 0.9, 2)) * 0.5
            g = world.cell_centre(int(c1), int(r1))
            pts = np.concatenate([[s, g], lattice])
            pts = pts[v.points_free(pts)]
            i, j = np.triu_indices(len(pts), 1)
            ok = v.segments_free(pts[i], pts[j])
            dist = np.linalg.norm(pts[i] - pts[j], axis=1)
            graph = sp.coo_matrix((dist[ok], (i[ok], j[ok])), shape=(len(pts),) * 2).tocsr()
            want = dijkstra(graph, directed=False, indices=0)[1]
            got = planner.plan(world, [PlanProblem((float(s[0]), float(s[1])), g)])[0]
            if np.isfinite(want):
                assert got.ok and got.length_m == pytest.approx(want, abs=1e-9)
            else:
                assert got.failure == PlanFailure.NO_PATH


# ---- the MovingAI benchmark maps ----------------------------------------------------------------
def _scen(name: str) -> tuple[PlanningWorld, list[ScenProblem]]:
    return PlanningWorld(load_movingai_map(MAPS / f"{name}.map")), load_movingai_scen(
        MAPS / f"{name}-even-1.scen"
    )


@needs_maps
@pytest.mark.parametrize("name", MAP_NAMES)
def test_astar_equals_the_scenario_optimum(name: str) -> None:
    world, scen = _scen(name)
    sample = scen[:: max(1, len(scen) // 60)]
    results = make_planner("astar").plan(world, [PlanProblem(p.start_xy, p.goal_xy) for p in sample])
    for p, r in zip(sample, results, strict=True):
        assert r.ok
        assert r.length_m == pytest.approx(p.optimal_length, rel=1e-6, abs=1e-6), p.line
    path = grid_path(world, sample[-1].start_xy, sample[-1].goal_xy)
    assert (
        path is not None and tuple(path[0]) == sample[-1].start_xy and tuple(path[-1]) == sample[-1].goal_xy
    )
    many = grid_paths(world, [PlanProblem(p.start_xy, p.goal_xy) for p in sample[:5]])
    assert [np.linalg.norm(np.diff(q, axis=0), axis=1).sum() for q in many if q is not None] == pytest.approx(
        [p.optimal_length for p in sample[:5]]
    )


@needs_maps
@pytest.mark.parametrize("name", MAP_NAMES)
def test_visibility_le_thetastar_le_astar(name: str) -> None:
    world, scen = _scen(name)
    sample = [p for p in scen if p.optimal_length < 60][::7]
    problems = [PlanProblem(p.start_xy, p.goal_xy) for p in sample[:6]]
    vis, theta, astar = (make_planner(n).plan(world, problems) for n in PLANNERS)
    for p, v, t, a in zip(problems, vis, theta, astar, strict=True):
        assert v.ok and t.ok and a.ok
        assert math.dist(p.start, p.goal) - 1e-9 <= v.length_m <= t.length_m + 1e-9
        assert t.length_m <= a.length_m + 1e-9


# ---- a robot with a radius ----------------------------------------------------------------------
def _clearance_ok(world: PlanningWorld, waypoints: np.ndarray, extra: list[Circle]) -> bool:
    """Dense samples of the path keep the radius from every blocked cell, the border and the circles."""
    pts = [waypoints[:1]]
    for a, b in itertools.pairwise(waypoints):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.005)))
        pts.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    p = np.concatenate(pts)
    rows, cols = np.nonzero(world.blocked)
    res, r = world.resolution_m, world.robot_radius_m
    x0, y0 = world.origin[0] + cols * res, world.origin[1] + rows * res
    dx = np.maximum(np.maximum(x0[None] - p[:, :1], p[:, :1] - (x0 + res)[None]), 0)
    dy = np.maximum(np.maximum(y0[None] - p[:, 1:], p[:, 1:] - (y0 + res)[None]), 0)
    ok = np.hypot(dx, dy).min(axis=1) >= r - 1e-9
    bx0, by0, bx1, by1 = world.bounds
    ok &= (p[:, 0] >= bx0 + r - 1e-9) & (p[:, 0] <= bx1 - r + 1e-9)
    ok &= (p[:, 1] >= by0 + r - 1e-9) & (p[:, 1] <= by1 - r + 1e-9)
    for c in extra:
        ok &= np.hypot(*(p - c.center).T) >= c.radius_m + r - 1e-9
    return bool(ok.all())


@pytest.mark.parametrize("with_circle", [False, True])
def test_paths_keep_the_robot_radius(with_circle: bool) -> None:
    occ = np.zeros((30, 40), dtype=np.int8)  # 4 m x 3 m at 0.1 m
    occ[5:25, 10:13] = OCCUPIED
    occ[0:12, 25:28] = OCCUPIED
    occ[18:30, 25:28] = OCCUPIED
    extra = [Circle(3.4, 1.5, 0.15)] if with_circle else []
    world = PlanningWorld(OccupancyGrid(occ, resolution_m=0.1), robot_radius_m=0.2, extra_obstacles=extra)
    problems = [PlanProblem((0.45, 0.45), (3.55, 2.55)), PlanProblem((0.45, 2.55), (3.75, 0.35))]
    lengths = {}
    for name in PLANNERS:
        results = make_planner(name).plan(world, problems)
        for r in results:
            assert r.ok, (name, r.failure)
            assert _clearance_ok(world, r.waypoints, extra), name
        lengths[name] = [r.length_m for r in results]
    for k, p in enumerate(problems):
        assert math.dist(p.start, p.goal) <= lengths["visibility"][k] <= lengths["astar"][k] + 1e-9
