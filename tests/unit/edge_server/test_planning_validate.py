"""The exact validators: the radius-0 grid rule of docs/design.md ("Grid geometry") against
hand cases and an exact rational reference, and the clearance tests against brute force."""

from __future__ import annotations

import itertools
import math
import time
from fractions import Fraction

import numpy as np
import pytest

from edge_server.planning.validate import (
    GridValidator,
    grid_points_free,
    grid_segments_free,
    points_clear_of_obstacles,
    points_clear_of_rects,
    segments_clear_of_obstacles,
    segments_clear_of_rects,
)
from edge_server.planning.world import PlanningWorld
from shared.geometry import Circle, ConvexPolygon, Obstacle
from shared.maps.grid import OCCUPIED, OccupancyGrid


def _grid(blocked_cells: list[tuple[int, int]], width: int, height: int) -> np.ndarray:
    """(H, W) bool with the given (col, row) cells blocked; cell (c, r) is [c, c+1] x [r, r+1]."""
    b = np.zeros((height, width), dtype=bool)
    for c, r in blocked_cells:
        b[r, c] = True
    return b


def _seg(blocked: np.ndarray, a: tuple[float, float], b: tuple[float, float]) -> bool:
    return bool(grid_segments_free(blocked, [a], [b], 1.0, (0.0, 0.0))[0])


def _pt(blocked: np.ndarray, p: tuple[float, float]) -> bool:
    return bool(grid_points_free(blocked, [p], 1.0, (0.0, 0.0))[0])


# ---- the radius-0 grid rule: hand cases ------------------------------------------------------------
def test_points_follow_the_convention() -> None:
    b = _grid([(1, 1), (2, 1), (0, 3), (1, 2)], 4, 4)  # (0,3)-(1,2) touch only at the corner (1, 3)
    assert not _pt(b, (1.5, 1.5))  # inside a blocked cell
    assert _pt(b, (1.5, 1.0))  # on the edge between a free and a blocked cell
    assert not _pt(b, (2.0, 1.5))  # on the edge shared by two blocked cells
    assert not _pt(b, (1.0, 3.0))  # a diagonal pinch
    assert _pt(b, (1.0, 1.0))  # a convex corner
    assert _pt(b, (3.0, 2.0))  # a corner with one blocked cell
    assert _pt(b, (0.0, 0.5))  # on the outer border beside a free cell
    assert not _pt(b, (0.0, 3.5))  # on the outer border beside a blocked cell
    assert not _pt(b, (-0.1, 0.5)) and not _pt(b, (4.5, 0.5))  # outside
    full = np.ones((2, 2), dtype=bool)
    assert not _pt(full, (1.0, 1.0))  # the corner of 4 blocked cells
    three = _grid([(0, 0), (1, 0), (0, 1)], 2, 2)
    assert _pt(three, (1.0, 1.0))  # a concave corner is on the boundary


def test_a_segment_between_free_points_can_clip_a_corner() -> None:
    b = _grid([(1, 1)], 3, 3)
    a, e = (0.5, 1.4), (1.6, 2.5)  # y = x + 0.9 cuts the corner of the cell [1, 2] x [1, 2]
    assert _pt(b, a) and _pt(b, e)
    assert not _seg(b, a, e)
    world = PlanningWorld(OccupancyGrid((b * OCCUPIED).astype(np.int8)))
    assert not world.path_valid([a, e])
    assert world.first_invalid_segment([(0.5, 0.5), a, e]) == 1


def test_touching_a_corner_and_sliding_along_edges_is_allowed() -> None:
    b = _grid([(1, 1)], 3, 3)
    assert _seg(b, (0.5, 1.5), (1.5, 2.5))  # touches the corner (1, 2)
    assert _seg(b, (0.0, 1.0), (3.0, 1.0))  # slides along the cell's bottom edge
    assert _seg(b, (1.0, 0.0), (1.0, 3.0))  # and along its left edge
    assert _seg(b, (1.0, 1.0), (2.0, 2.0)) is False  # the cell's diagonal crosses its interior
    wall = _grid([(c, 1) for c in range(4)], 4, 3)
    assert _seg(wall, (0.0, 1.0), (4.0, 1.0))  # along a wall, the free side below
    assert _seg(wall, (0.2, 0.5), (3.0, 1.0))  # ending on the wall
    assert _seg(b, (0.0, 0.0), (0.0, 3.0))  # along the outer border beside free cells


def test_squeezing_through_a_diagonal_pinch_is_rejected() -> None:
    b = _grid([(0, 0), (1, 1)], 2, 2)
    assert not _seg(b, (0.5, 1.5), (1.5, 0.5))  # through the pinch at (1, 1)
    assert not _seg(b, (0.2, 1.8), (1.5, 0.5))  # also when not symmetric
    assert not _seg(b, (0.5, 1.5), (1.0, 1.0))  # ending at the pinch
    assert _seg(b, (0.5, 1.5), (0.9, 1.1))  # stopping just short of it


def test_running_along_an_edge_between_two_blocked_cells_is_rejected() -> None:
    b = _grid([(1, 0), (1, 1), (2, 0), (2, 1)], 4, 3)
    assert not _seg(b, (2.0, 0.0), (2.0, 2.0))  # between the columns 1 and 2
    assert not _seg(b, (1.0, 1.0), (3.0, 1.0))  # between the rows 0 and 1
    assert _seg(b, (1.0, 2.0), (3.0, 2.0))  # along the top, free above
    edge = _grid([(0, 0), (0, 1)], 2, 2)
    assert not _seg(edge, (0.0, 0.0), (0.0, 2.0))  # the border beside blocked cells: outside is blocked
    assert not _seg(b, (0.5, 0.5), (3.5, 0.5))  # straight through
    assert not _seg(b, (0.5, 0.5), (4.5, 0.5))  # leaving the grid


def test_metres_resolution_and_origin() -> None:
    b = _grid([(1, 1)], 3, 3)
    res, origin = 0.05, (-3.0, 1.25)
    v = GridValidator(b, res, origin)
    corner = np.array(origin) + np.array([1.0, 2.0]) * res  # a corner computed in metres
    start = np.array(origin) + np.array([0.5, 1.5]) * res
    assert v.segments_free([start], [corner]).all()
    inside = np.array(origin) + np.array([1.5, 1.5]) * res
    assert not v.points_free([inside]).any()
    assert not v.points_free([[np.nan, 0.0], [np.inf, 1.0]]).any()


# ---- the radius-0 grid rule: exact rational reference ----------------------------------------------
def _cell_blocked(b: np.ndarray, c: int, r: int) -> bool:
    h, w = b.shape
    return not (0 <= c < w and 0 <= r < h) or bool(b[r, c])


def _ref_point(b: np.ndarray, x: Fraction, y: Fraction) -> bool:
    h, w = b.shape
    if not (0 <= x <= w and 0 <= y <= h):
        return False
    cx, cy = math.floor(x), math.floor(y)
    if x.denominator == 1 and y.denominator == 1:
        q = [_cell_blocked(b, cx + i, cy + j) for j in (-1, 0) for i in (-1, 0)]  # ll, lr, ul, ur
        pinch = (q[0] and q[3] and not q[1] and not q[2]) or (q[1] and q[2] and not q[0] and not q[3])
        return not (all(q) or pinch)
    if x.denominator == 1:
        return not (_cell_blocked(b, cx - 1, cy) and _cell_blocked(b, cx, cy))
    if y.denominator == 1:
        return not (_cell_blocked(b, cx, cy - 1) and _cell_blocked(b, cx, cy))
    return not _cell_blocked(b, cx, cy)


def _ref_segment(b: np.ndarray, a: tuple[Fraction, Fraction], e: tuple[Fraction, Fraction]) -> bool:
    """Exact: every crossing point and the midpoint of every stretch between crossings must be free."""
    (ax, ay), (bx, by) = a, e
    ts = {Fraction(0), Fraction(1)}
    for p0, p1 in ((ax, bx), (ay, by)):
        if p1 != p0:
            for k in range(math.floor(min(p0, p1)), math.ceil(max(p0, p1)) + 1):
                t = (k - p0) / (p1 - p0)
                if 0 < t < 1:
                    ts.add(t)
    order = sorted(ts)
    probes = order + [(t0 + t1) / 2 for t0, t1 in itertools.pairwise(order)]
    return all(_ref_point(b, ax + t * (bx - ax), ay + t * (by - ay)) for t in probes)


@pytest.mark.parametrize("denominators", [(1, 2, 4), (None,)])
def test_agrees_with_the_exact_reference_on_random_grids(denominators: tuple[int | None, ...]) -> None:
    """Endpoints on a quarter lattice (many corner, edge and pinch cases) and at random floats (exact as
    Fractions)."""
    rng = np.random.default_rng(7)
    res, origin = 0.5, np.array([-1.0, 2.0])
    for _ in range(120):
        h, w = (int(v) for v in rng.integers(1, 7, 2))
        b = rng.random((h, w)) < rng.uniform(0.1, 0.6)
        pts = []
        for _ in range(80):
            den = denominators[int(rng.integers(len(denominators)))]
            if den is None:
                pts.append(
                    (Fraction(float(rng.uniform(-0.5, w + 0.5))), Fraction(float(rng.uniform(-0.5, h + 0.5))))
                )
            else:
                pts.append(
                    (
                        Fraction(int(rng.integers(-1, w * den + 2)), den),
                        Fraction(int(rng.integers(-1, h * den + 2)), den),
                    )
                )
        a_cells, b_cells = pts[:40], pts[40:]
        a_m = np.array([[float(x), float(y)] for x, y in a_cells]) * res + origin
        b_m = np.array([[float(x), float(y)] for x, y in b_cells]) * res + origin
        v = GridValidator(b, res, origin)
        got = v.segments_free(a_m, b_m)
        want = [_ref_segment(b, p, q) for p, q in zip(a_cells, b_cells, strict=True)]
        assert got.tolist() == want
        assert v.points_free(a_m).tolist() == [_ref_point(b, *p) for p in a_cells]


def test_agrees_with_dense_sampling_on_random_segments() -> None:
    """Random float segments: a sampled point inside a blocked cell always means rejection; rejections
    with no sampled witness are rare (clips thinner than the sampling step)."""
    rng = np.random.default_rng(11)
    b = rng.random((12, 16)) < 0.25
    a = rng.uniform(0, [16, 12], (2000, 2))
    e = rng.uniform(0, [16, 12], (2000, 2))
    got = grid_segments_free(b, a, e, 1.0, (0.0, 0.0))
    t = np.linspace(0.0, 1.0, 4001)
    pts = a[:, None] + t[None, :, None] * (e - a)[:, None]
    cells = np.minimum(np.floor(pts).astype(int), [15, 11])
    sampled_free = ~b[cells[..., 1], cells[..., 0]].any(axis=1)
    assert not (got & ~sampled_free).any()
    assert (got == sampled_free).mean() > 0.99


def test_fast_on_many_segments() -> None:
    rng = np.random.default_rng(0)
    b = rng.random((164, 340)) < 0.3
    a = rng.uniform(0, [340, 164], (100_000, 2))
    ang = rng.uniform(0, 2 * np.pi, len(a))
    e = np.clip(a + rng.uniform(0, 50, (len(a), 1)) * np.stack([np.cos(ang), np.sin(ang)], 1), 0, [340, 164])
    v = GridValidator(b, 1.0, (0.0, 0.0))
    v.segments_free(a[:1000], e[:1000])
    t0 = time.perf_counter()
    v.segments_free(a, e)
    assert time.perf_counter() - t0 < 5.0  # about 0.3 s here; generous for slow CI machines


# ---- clearance against rectangles and obstacles ---------------------------------------------------
def _brute_point_rect(p: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """(N,) distance (0 inside) from points to the nearest rectangle, by the textbook formula."""
    dx = np.maximum(np.maximum(rects[None, :, 0] - p[:, None, 0], p[:, None, 0] - rects[None, :, 2]), 0)
    dy = np.maximum(np.maximum(rects[None, :, 1] - p[:, None, 1], p[:, None, 1] - rects[None, :, 3]), 0)
    return np.asarray(np.hypot(dx, dy).min(axis=1))


def test_points_clear_of_rects_matches_brute_force() -> None:
    rng = np.random.default_rng(1)
    lo = rng.uniform(0, 100, (400, 2))
    rects = np.concatenate([lo, lo + rng.uniform(0.2, 6, (400, 2))], axis=1)
    p = rng.uniform(-5, 105, (5000, 2))
    d = _brute_point_rect(p, rects)
    for c in (0.3, 2.0):
        assert points_clear_of_rects(rects, p, c).tolist() == (d >= c - 1e-9).tolist()
    assert points_clear_of_rects(rects, p, 0.0).sum() >= (d > 0).sum()  # boundaries count as clear


def test_segments_clear_of_rects_hand_cases() -> None:
    r = np.array([[0.0, 0.0, 2.0, 1.0]])

    def seg(a: tuple[float, float], b: tuple[float, float], c: float) -> bool:
        return bool(segments_clear_of_rects(r, [a], [b], c)[0])

    assert seg((-1.0, 1.5), (3.0, 1.5), 0.5)  # parallel at exactly the clearance: touching is allowed
    assert not seg((-1.0, 1.4999), (3.0, 1.4999), 0.5)
    assert not seg((-10.0, 0.5), (10.0, 0.5), 0.1)  # crosses; endpoints and corners are all far away
    assert seg((-1.0, 1.0), (3.0, 1.0), 0.0) and not seg((-1.0, 0.9), (3.0, 0.9), 0.0)
    # nearest to a rectangle corner: the segment x + y = 4 is sqrt(2)/2 from the corner (2, 1)
    assert seg((4.0, 0.0), (0.0, 4.0), math.sqrt(0.5) - 1e-7)
    assert not seg((4.0, 0.0), (0.0, 4.0), math.sqrt(0.5) + 1e-7)


def test_segments_clear_of_rects_matches_dense_sampling() -> None:
    rng = np.random.default_rng(2)
    lo = rng.uniform(0, 40, (150, 2))
    rects = np.concatenate([lo, lo + rng.uniform(0.2, 4, (150, 2))], axis=1)
    a = rng.uniform(-2, 42, (400, 2))
    b = a + rng.normal(0, 8, (400, 2))
    t = np.linspace(0, 1, 401)
    pts = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 2)
    near = _brute_point_rect(pts, rects).reshape(len(a), -1).min(axis=1)
    for c in (0.0, 0.4, 1.5):
        got = segments_clear_of_rects(rects, a, b, c)
        assert not (got & (near < c - 0.05)).any()
        assert got[near > c + 0.05].all()


def test_obstacles_circle_and_polygon() -> None:
    disc = Circle(0.0, 0.0, 1.0)
    tri = ConvexPolygon(np.array([[3.0, 0.0], [5.0, 0.0], [4.0, 2.0]]))
    obs: list[Obstacle] = [disc, tri]
    a, b = (
        np.array([[-2.0, 1.0], [-2.0, 0.9], [-2.0, 1.5], [2.0, 3.0]]),
        np.array([[2.0, 1.0], [2.0, 0.9], [2.0, 1.5], [6.0, 3.0]]),
    )
    assert segments_clear_of_obstacles(obs, a, b, 0.0).tolist() == [True, False, True, True]
    assert segments_clear_of_obstacles(obs, a, b, 0.5).tolist() == [False, False, True, True]
    assert segments_clear_of_obstacles(obs, a, b, 1.0).tolist() == [False, False, False, True]  # apex 1 away
    assert not segments_clear_of_obstacles(obs, [[4.0, 3.0]], [[4.0, -3.0]], 0.0)[0]  # through the triangle
    assert segments_clear_of_obstacles(obs, [[4.0, 3.0]], [[4.0, 2.0]], 0.0)[0]  # ends on its apex
    p = np.array([[0.0, 1.0], [0.0, 0.5], [4.0, 2.5], [4.0, 1.0], [10.0, 10.0]])
    assert points_clear_of_obstacles(obs, p, 0.0).tolist() == [True, False, True, False, True]
    assert points_clear_of_obstacles(obs, p, 0.5).tolist() == [False, False, True, False, True]
    assert points_clear_of_obstacles([], p, 0.5).all()


@pytest.mark.parametrize("radius_m", [0.0, 0.35])
def test_a_world_derived_with_obstacles_equals_one_built_from_scratch(radius_m: float) -> None:
    # the fused map's worlds share the base grid's tables (`with_obstacles`): every view and every
    # answer must be those of a world built with the same extra obstacles from scratch
    from edge_server.planning import PlanProblem, make_planner
    from edge_server.planning.anyangle import corner_lattice
    from edge_server.planning.gridsearch import grid_graph

    rng = np.random.default_rng(3)
    occ = np.zeros((30, 40), dtype=np.int8)
    for _ in range(20):
        c, r = int(rng.integers(0, 37)), int(rng.integers(0, 27))
        occ[r : r + int(rng.integers(1, 4)), c : c + int(rng.integers(1, 4))] = OCCUPIED
    grid = OccupancyGrid(occ, resolution_m=0.5)
    extra = [ConvexPolygon.rectangle(x, y, x + 0.5, y + 1.0) for x, y in rng.uniform(0, 14, size=(6, 2))]
    plain = PlanningWorld(grid, robot_radius_m=radius_m)
    plain.search_blocked, grid_graph(plain)  # the base's tables exist before the derived world's
    derived = plain.with_obstacles(extra)
    fresh = PlanningWorld(grid, robot_radius_m=radius_m, extra_obstacles=extra)
    assert np.array_equal(derived.rects_m, fresh.rects_m)
    assert np.array_equal(derived.search_blocked, fresh.search_blocked)
    assert np.array_equal(grid_graph(derived).free, grid_graph(fresh).free)
    assert (grid_graph(derived).graph != grid_graph(fresh).graph).nnz == 0
    lat_d, lat_f = corner_lattice(derived), corner_lattice(fresh)
    assert np.array_equal(lat_d.free, lat_f.free) and (lat_d.graph != lat_f.graph).nnz == 0
    assert lat_d.graph.nnz < corner_lattice(plain).graph.nnz  # the extra obstacles took edges
    pts = rng.uniform(0, [20, 15], size=(400, 2))
    assert np.array_equal(derived.points_free(pts), fresh.points_free(pts))
    assert np.array_equal(
        derived.segments_free(pts[:200], pts[200:]), fresh.segments_free(pts[:200], pts[200:])
    )
    free = pts[fresh.points_free(pts)]
    problems = [PlanProblem(tuple(free[i]), tuple(free[-1 - i])) for i in range(5)]
    astar = make_planner("astar")
    for a, b in zip(astar.plan(derived, problems), astar.plan(fresh, problems), strict=True):
        assert a.ok == b.ok and (not a.ok or np.allclose(a.waypoints, b.waypoints))
    with pytest.raises(ValueError, match="without extra obstacles"):
        derived.with_obstacles(extra)


def test_paths_valid_is_path_valid_of_each_path() -> None:
    # one exact check of every path's segments together: the answer per path is `path_valid`'s, also
    # for single points, non-finite points and paths of one invalid segment among valid ones
    rng = np.random.default_rng(5)
    occ = np.zeros((20, 30), dtype=np.int8)
    occ[5:15, 10:12] = OCCUPIED
    world = PlanningWorld(
        OccupancyGrid(occ, resolution_m=0.5),
        robot_radius_m=0.3,
        extra_obstacles=[ConvexPolygon.rectangle(10.0, 1.0, 11.0, 2.0)],
    )
    paths = [rng.uniform(0.5, [14.5, 9.5], size=(int(rng.integers(1, 6)), 2)) for _ in range(60)]
    paths += [np.array([[1.0, 1.0], [np.nan, 2.0], [3.0, 3.0]]), np.array([[2.0, 8.0]])]
    expected = [world.path_valid(p) for p in paths]
    assert world.paths_valid(paths) == expected
    assert True in expected and False in expected  # both answers are exercised
    assert world.paths_valid([]) == []
