"""The `anyangle` corner-lattice search: valid paths, near the any-angle optimum where centre-Theta* is
not, the robot radius honoured, clean failures, batches equal to one-by-one runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge_server.planning import PlanFailure, PlanningWorld, PlanProblem, make_planner, path_length
from edge_server.planning.anyangle import anyangle_paths, corner_lattice
from edge_server.planning.sa import SAConfig
from shared.maps.grid import OCCUPIED, OccupancyGrid


def make_world(
    width: int, height: int, boxes: list[tuple[int, int, int, int]], *, radius_m: float = 0.0
) -> PlanningWorld:
    """A 1 m grid of `width` x `height` cells; each box (col0, row0, col1, row1), half-open, is occupied."""
    occ = np.zeros((height, width), dtype=np.int8)
    for c0, r0, c1, r1 in boxes:
        occ[r0:r1, c0:c1] = OCCUPIED
    return PlanningWorld(OccupancyGrid(occ), robot_radius_m=radius_m)


BOX = (12, 6, 18, 14)  # x in [12, 18], y in [6, 14]
BOX_START, BOX_GOAL = (5.5, 9.5), (25.5, 10.5)
# the any-angle optimum passes under the box, through its corners (12, 6) and (18, 6)
BOX_OPTIMUM_M = math.dist(BOX_START, (12, 6)) + 6.0 + math.dist((18, 6), BOX_GOAL)
# a wall x in [10, 11] with a one-cell door y in [9, 10], and a wide way round above y = 16
DOOR_WALL = [(10, 0, 11, 9), (10, 10, 11, 16)]


def test_box_matches_the_optimum_where_centre_thetastar_does_not() -> None:
    world = make_world(30, 20, [BOX])
    problem = PlanProblem(BOX_START, BOX_GOAL)
    path = anyangle_paths(world, [problem])[0]
    assert path is not None
    assert world.path_valid(path)
    np.testing.assert_allclose(path[[0, -1]], [BOX_START, BOX_GOAL])
    # centre-Theta* can only bend at cell centres, half a cell off the box's corners
    theta = make_planner("thetastar").plan(world, [problem])[0]
    assert theta.ok
    assert path_length(path) == pytest.approx(BOX_OPTIMUM_M, abs=1e-9)
    assert path_length(path) < theta.length_m - 0.05


@pytest.mark.parametrize("name", ["random", "rooms"])
def test_paths_are_valid_and_no_longer_than_thetastar(name: str) -> None:
    rng = np.random.default_rng(7)
    if name == "random":
        occ = (rng.random((24, 24)) < 0.2).astype(np.int8) * OCCUPIED
    else:  # rooms joined by one-cell doors, the room-32-32-4 pattern
        occ = np.zeros((24, 24), dtype=np.int8)
        occ[8, :] = occ[16, :] = occ[:, 8] = occ[:, 16] = OCCUPIED
        for k in (3, 12, 20):
            occ[8, k] = occ[16, k] = occ[k, 8] = occ[k, 16] = 0
    world = PlanningWorld(OccupancyGrid(occ))
    free = np.argwhere(~world.search_blocked)
    pairs = rng.choice(len(free), size=(12, 2))
    problems = [
        PlanProblem(world.cell_centre(*free[i][::-1]), world.cell_centre(*free[j][::-1])) for i, j in pairs
    ]
    found = make_planner("anyangle").plan(world, problems)
    theta = make_planner("thetastar").plan(world, problems)
    exact = make_planner("visibility").plan(world, problems)
    for f, t, e in zip(found, theta, exact, strict=True):
        assert f.ok == e.ok
        if not f.ok:
            assert f.failure is PlanFailure.NO_PATH
            continue
        assert world.path_valid(f.waypoints)
        assert f.length_m >= e.length_m - 1e-9
        assert f.length_m <= t.length_m + 1e-9


def test_radius_is_honoured() -> None:
    start, goal = (5.5, 9.5), (15.5, 9.5)
    thin = make_world(20, 20, DOOR_WALL)
    through = anyangle_paths(thin, [PlanProblem(start, goal)])[0]
    assert through is not None
    assert path_length(through) == pytest.approx(10.0)  # straight through the door
    wide = make_world(20, 20, DOOR_WALL, radius_m=0.6)  # the robot does not fit the door
    result = make_planner("anyangle").plan(wide, [PlanProblem(start, goal)])[0]
    assert result.ok
    assert wide.path_valid(result.waypoints)
    assert np.max(result.waypoints[:, 1]) > 16.0  # round the wall's top end
    # every lattice vertex is a free point for the robot, and inside the inflated grid's free cells
    lat = corner_lattice(wide)
    nodes = np.flatnonzero(lat.free.ravel())
    assert wide.points_free(lat.points[nodes]).all()


def test_no_path_and_blocked_endpoints() -> None:
    world = make_world(20, 10, [(10, 0, 11, 10)])  # a wall cuts the map in two
    found = make_planner("anyangle").plan(
        world, [PlanProblem((2.5, 5.5), (17.5, 5.5)), PlanProblem((10.5, 5.5), (2.5, 5.5))]
    )
    assert found[0].failure is PlanFailure.NO_PATH
    assert found[1].failure is PlanFailure.START_BLOCKED
    assert anyangle_paths(world, [PlanProblem((2.5, 5.5), (2.5, 5.5))])[0] is not None


def test_batch_equals_one_by_one() -> None:
    world = make_world(30, 20, [BOX, (4, 14, 10, 15)])
    problems = [PlanProblem((1.5 + k, 1.5 + (k % 7)), (28.5 - k, 18.5 - (k % 5))) for k in range(9)]
    together = anyangle_paths(world, problems)
    for problem, path in zip(problems, together, strict=True):
        alone = anyangle_paths(world, [problem])[0]
        assert path is not None and alone is not None
        np.testing.assert_allclose(path, alone)


def test_sa_starts_from_anyangle() -> None:
    assert "anyangle" in SAConfig().initial
    world = make_world(30, 20, [BOX])
    problem = PlanProblem(BOX_START, BOX_GOAL)
    result = make_planner("sa", iterations=30).plan(world, [problem])[0]
    assert result.ok
    assert result.length_m <= BOX_OPTIMUM_M + 1e-6


@pytest.mark.parametrize("radius_m", [0.0, 0.3])
def test_the_quick_refusal_never_refuses_a_free_segment(radius_m: float) -> None:
    # random boxes, random free endpoints: a segment refused by the sample test is never free under the
    # exact test (for any radius), and the combined test equals the exact one segment for segment
    from edge_server.planning.anyangle import _segments_free, _surely_blocked

    rng = np.random.default_rng(11)
    boxes = []
    for _ in range(25):
        c, r = int(rng.integers(0, 38)), int(rng.integers(0, 28))
        boxes.append((c, r, c + int(rng.integers(1, 4)), r + int(rng.integers(1, 4))))
    boxes.append((5, 5, 6, 6))  # a single cell, which a segment can clip at a corner
    world = make_world(40, 30, boxes, radius_m=radius_m)
    pts = rng.uniform(0.0, [40.0, 30.0], size=(3000, 2))
    pts = np.vstack([pts, np.floor(pts[:500])])  # lattice points too: segments along grid lines
    pts = pts[world.points_free(pts)]
    a, b = pts[rng.integers(0, len(pts), 4000)], pts[rng.integers(0, len(pts), 4000)]
    exact = world.segments_free(a, b)
    refused = _surely_blocked(world, a, b)
    assert refused.any() and not (refused & exact).any()
    assert np.array_equal(_segments_free(world, a, b), exact)
