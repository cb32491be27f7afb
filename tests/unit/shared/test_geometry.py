"""Obstacle shapes, batched collision queries and the grid rectangle decomposition."""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import shared.geometry
from shared.geometry import (
    DEFAULT_CORNER_STEP_RAD,
    Circle,
    ConvexPolygon,
    ObstacleSet,
    decompose_rectangles,
    diagonal_pinch_corners,
    discs_ray_cast,
    rectangles_to_polygons,
    segment_hits_any,
    segments_hit_any,
)

SQUARE = ConvexPolygon.rectangle(0.0, 0.0, 2.0, 1.0)  # [0, 2] x [0, 1]
DISC = Circle(0.0, 0.0, 1.0)


def random_convex(seed: int) -> ConvexPolygon:
    """A random convex polygon: sorted angles on an ellipse, rotated and moved (points on a convex curve)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 9))
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    if np.min(np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))) < 0.05:
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 1)
    pts = np.stack([rng.uniform(0.5, 3) * np.cos(ang), rng.uniform(0.5, 3) * np.sin(ang)], axis=1)
    rot = rng.uniform(0, np.pi)
    c, s = math.cos(rot), math.sin(rot)
    return ConvexPolygon(pts @ np.array([[c, s], [-s, c]]) + rng.uniform(-5, 5, 2))


def boundary_samples(poly: ConvexPolygon, per_edge: int = 50) -> np.ndarray:
    v = poly.vertices
    t = np.linspace(0, 1, per_edge, endpoint=False)[:, None, None]
    return (v[None] + t * (np.roll(v, -1, axis=0) - v)[None]).reshape(-1, 2)


def test_public_api_is_all() -> None:
    modules = {"convex", "grid_decomp", "primitives", "raycast", "shapes"}
    public = {n for n in dir(shared.geometry) if not n.startswith("_")} - modules
    assert public == set(shared.geometry.__all__)


# --- construction ---------------------------------------------------------------------------------


def test_polygon_is_normalised_counter_clockwise_without_redundant_vertices() -> None:
    cw = ConvexPolygon(np.array([[0, 0], [0, 1], [1, 1], [1, 0]]))
    assert np.array_equal(cw.vertices, [[1, 0], [1, 1], [0, 1], [0, 0]])
    messy = ConvexPolygon(np.array([[0, 0], [1, 0], [2, 0], [2, 2], [2, 2], [0, 2], [0, 0]]))
    assert messy == ConvexPolygon.rectangle(2, 2, 0, 0)
    assert not messy.vertices.flags.writeable
    assert hash(SQUARE) == hash(ConvexPolygon.rectangle(0, 0, 2, 1))
    assert ConvexPolygon.rectangle(2, 1, 0, 0) == SQUARE


STAR = [[math.cos(a), math.sin(a)] for a in np.linspace(0, 4 * np.pi, 11)[:-1]]  # winds twice


@pytest.mark.parametrize(
    ("vertices", "reason"),
    [
        ([[0, 0], [1, 0]], "at least 3"),
        ([[0, 0], [1, 0], [2, 0]], "collinear"),
        ([[0, 0], [1, 0], [0, 1], [1, 1]], "self-intersecting"),
        ([[0, 0], [2, 0], [1, 1], [2, 2], [0, 2]], "not convex"),
        ([[0, 0], [1, 0], [math.nan, 1]], "finite"),
        (STAR, "self-intersecting"),
    ],
)
def test_invalid_polygons_raise_clear_errors(vertices: list[list[float]], reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        ConvexPolygon(np.array(vertices, dtype=float))


def test_invalid_circles_and_rectangles() -> None:
    with pytest.raises(ValueError, match="radius"):
        Circle(0, 0, 0)
    with pytest.raises(ValueError, match="finite"):
        Circle(0, math.inf, 1)
    with pytest.raises(ValueError, match="zero area"):
        ConvexPolygon.rectangle(0, 0, 0, 1)


# --- contains and signed distance -------------------------------------------------------------


def test_contains_is_strict_interior() -> None:
    pts = np.array([[1, 0.5], [0, 0], [1, 1], [2, 0.5], [0.0, 0.3], [3, 3], [1, 1e-6]])
    assert SQUARE.contains(pts).tolist() == [True, False, False, False, False, False, True]
    assert DISC.contains(np.array([[0, 0], [1, 0], [0, -1], [0.6, 0.6], [0.8, 0.8]])).tolist() == [
        True,
        False,
        False,
        True,
        False,
    ]


def test_signed_distance_hand_values() -> None:
    sd = SQUARE.signed_distance(np.array([[1, 0.5], [3, 0.5], [3, 2], [1, 0.9], [-1, -1]]))
    assert sd == pytest.approx([-0.5, 1.0, math.sqrt(2), -0.1, math.sqrt(2)])
    assert DISC.signed_distance(np.array([[0, 0], [3, 4]])) == pytest.approx([-1, 4])


@given(st.integers(0, 2**32 - 1))
def test_polygon_signed_distance_matches_dense_boundary(seed: int) -> None:
    poly = random_convex(seed)
    rng = np.random.default_rng(seed + 1)
    x0, y0, x1, y1 = poly.bounds()
    pts = rng.uniform([x0 - 2, y0 - 2], [x1 + 2, y1 + 2], (40, 2))
    sd = poly.signed_distance(pts)
    dense = boundary_samples(poly, per_edge=400)
    brute = np.min(np.linalg.norm(pts[:, None] - dense[None], axis=2), axis=1)
    assert np.abs(np.abs(sd) - brute).max() < 0.05
    inside = poly.contains(pts)
    assert np.array_equal(inside, sd < 0)


# --- segments -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("a", "b", "hits"),
    [
        ((-1, 0.5), (3, 0.5), True),  # crosses
        ((-1, -1), (1, 1), True),  # enters through a corner region
        ((-1, 1), (1, -1), False),  # touches the corner (0, 0) only
        ((-1, 0), (3, 0), False),  # slides along the bottom edge
        ((0.5, 1), (1.5, 1), False),  # along part of the top edge
        ((2, -1), (2, 3), False),  # along the right edge and beyond
        ((-1, 0.5), (0, 0.5), False),  # ends on the boundary from outside
        ((1, 0.5), (5, 0.5), True),  # starts inside
        ((0.5, 0.5), (1.5, 0.5), True),  # wholly inside
        ((1, 0.5), (1, 0.5), True),  # a point inside
        ((0, 0.5), (0, 0.5), False),  # a point on the boundary
        ((-1, 1.5), (1, -1), True),  # clips the corner
        ((3, 0), (4, 1), False),  # far away
    ],
)
def test_polygon_segment_cases(a: tuple[float, float], b: tuple[float, float], hits: bool) -> None:
    assert SQUARE.intersects_segment(np.array(a, float), np.array(b, float)) is hits
    assert SQUARE.segments_intersect(np.array([a], float), np.array([b], float)).tolist() == [hits]


def test_circle_segment_cases() -> None:
    starts = np.array([[-2, 1], [-2, 0.99], [-2, 0], [1, 0], [2, 2], [0.1, 0.1]])
    ends = np.array([[2, 1], [2, 0.99], [-1, 0], [3, 0], [3, 3], [0.2, 0.1]])
    assert DISC.segments_intersect(starts, ends).tolist() == [False, True, False, False, False, True]
    assert DISC.intersects_segment(np.array([-2.0, 0.0]), np.array([2.0, 0.0]))


def test_diagonal_through_touching_corners_is_allowed_between_rectangles() -> None:
    # two blocked cells touching only at (1, 1): boundary contact on both, so not a hit by itself
    cells = [ConvexPolygon.rectangle(0, 0, 1, 1), ConvexPolygon.rectangle(1, 1, 2, 2)]
    assert not segment_hits_any(cells, np.array([0.0, 2.0]), np.array([2.0, 0.0]))
    assert segment_hits_any(cells, np.array([0.0, 0.0]), np.array([2.0, 2.0]))


# --- ray casts ------------------------------------------------------------------------------


def test_polygon_ray_cast_hand_values() -> None:
    origin = np.array([-1.0, 0.5])
    angles = np.array([0.0, math.pi, math.atan2(0.5, 1.0), math.atan2(1.0, 1.0), -math.atan2(0.5, 1.0)])
    d = SQUARE.ray_cast(origin, angles, 10.0)
    assert d[0] == pytest.approx(1.0)
    assert d[1] == math.inf
    assert d[2] == pytest.approx(math.hypot(1, 0.5))  # reaches the corner (0, 1)
    assert d[3] == math.inf  # passes above the corner
    assert d[4] == pytest.approx(math.hypot(1, 0.5))  # the corner (0, 0)
    assert SQUARE.ray_cast(origin, angles[:1], 0.5)[0] == math.inf  # beyond max range
    assert SQUARE.ray_cast(np.array([1.0, 0.5]), angles, 10.0).tolist() == [0.0] * 5  # inside
    below = SQUARE.ray_cast(np.array([1.0, -3.0]), np.array([math.pi / 2, math.atan2(3, 0.5)]), 10.0)
    assert below == pytest.approx([3.0, math.hypot(0.5, 3)])
    corner = SQUARE.ray_cast(np.array([1.0, -3.0]), np.array([math.atan2(3, 1)]), 10.0)
    assert corner == pytest.approx([math.hypot(1, 3)])  # exactly through the corner (2, 0)


def test_circle_ray_cast_hand_values() -> None:
    d = DISC.ray_cast(np.array([-3.0, 0.0]), np.array([0.0, math.asin(1 / 3), 0.5, math.pi]), 10.0)
    assert d[0] == pytest.approx(2.0)
    assert d[1] == pytest.approx(math.sqrt(8), abs=1e-4)  # tangent: sqrt(2·r·tol) sensitive
    assert d[2] == math.inf
    assert d[3] == math.inf
    assert DISC.ray_cast(np.array([0.2, 0.0]), np.array([0.0, 2.0]), 5.0).tolist() == [0.0, 0.0]
    assert DISC.ray_cast(np.array([-3.0, 0.0]), np.array([0.0]), 1.5)[0] == math.inf


# --- inflation and half-planes --------------------------------------------------------------


def points_at_distance(poly: ConvexPolygon, radius: float) -> np.ndarray:
    """Points at distance exactly `radius` outside `poly`: edge offsets and corner arcs."""
    v, hp = poly.vertices, poly.halfplanes()
    t = np.linspace(0, 1, 20)[:, None, None]
    edges = v[None] + t * (np.roll(v, -1, axis=0) - v)[None] + radius * hp[None, :, :2]
    normal = np.arctan2(hp[:, 1], hp[:, 0])
    arcs = []
    for i in range(len(v)):
        sweep = (normal[i] - normal[i - 1]) % (2 * np.pi)
        ang = normal[i - 1] + np.linspace(0, sweep, 30)
        arcs.append(v[i] + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1))
    return np.concatenate([edges.reshape(-1, 2), *arcs])


@settings(max_examples=60)
@given(st.integers(0, 2**32 - 1), st.floats(0.01, 2.0))
def test_inflation_contains_minkowski_sum_with_bounded_overshoot(seed: int, radius: float) -> None:
    poly = random_convex(seed)
    grown = poly.inflated(radius)
    on_sum_boundary = points_at_distance(poly, radius)
    assert poly.signed_distance(on_sum_boundary) == pytest.approx(radius)
    tol = 1e-9 * max(1.0, radius)
    assert grown.signed_distance(on_sum_boundary).max() <= tol
    assert not grown.contains(on_sum_boundary).all()  # they lie on or near its boundary, not deep inside
    overshoot = poly.signed_distance(grown.vertices) - radius
    assert overshoot.max() <= radius * (1 / math.cos(DEFAULT_CORNER_STEP_RAD / 2) - 1) + tol
    assert overshoot.min() >= -tol
    assert poly.inflated(0.0) is poly
    with pytest.raises(ValueError):
        poly.inflated(-1.0)


def test_circle_inflation_is_exact() -> None:
    assert DISC.inflated(0.5) == Circle(0.0, 0.0, 1.5)


@given(st.integers(0, 2**32 - 1))
def test_halfplanes_sign(seed: int) -> None:
    poly = random_convex(seed)
    hp = poly.halfplanes()
    assert hp.shape == (len(poly.vertices), 3)
    assert np.linalg.norm(hp[:, :2], axis=1) == pytest.approx(1.0)
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = poly.bounds()
    pts = rng.uniform([x0 - 1, y0 - 1], [x1 + 1, y1 + 1], (200, 2))
    values = pts @ hp[:, :2].T + hp[:, 2]
    assert np.array_equal(np.all(values < 0, axis=1), poly.contains(pts, tol_m=0.0))
    assert (boundary_samples(poly) @ hp[:, :2].T + hp[:, 2]).max(axis=1) == pytest.approx(0.0, abs=1e-9)


def test_circle_halfplanes_circumscribe() -> None:
    circle = Circle(1.0, -2.0, 0.5)
    hp = circle.halfplanes(n_sides=8)
    assert hp.shape == (8, 3)
    ang = np.linspace(0, 2 * np.pi, 100)
    r = np.sqrt(np.random.default_rng(0).uniform(0, 0.5**2 * 0.999, 100))
    inside = np.stack([1 + r * np.cos(ang), -2 + r * np.sin(ang)], axis=1)
    assert (inside @ hp[:, :2].T + hp[:, 2] < 0).all()
    on_circle = np.stack([1 + 0.5 * np.cos(ang), -2 + 0.5 * np.sin(ang)], axis=1)
    assert (on_circle @ hp[:, :2].T + hp[:, 2] <= 1e-12).all()
    assert circle.as_polygon(8).contains(inside).all()
    assert not (np.array([[3.0, -2.0]]) @ hp[:, :2].T + hp[:, 2] < 0).all()


# --- batched queries --------------------------------------------------------------------------


@settings(max_examples=40)
@given(st.integers(0, 2**32 - 1))
def test_obstacle_set_agrees_with_single_shapes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    obstacles: list[Circle | ConvexPolygon] = [random_convex(seed + k) for k in range(4)]
    obstacles += [Circle(*rng.uniform(-5, 5, 2), rng.uniform(0.2, 2)) for _ in range(3)]
    # grid-aligned rectangles too, so segments touch their edges and corners exactly
    obstacles += [ConvexPolygon.rectangle(k, 0, k + 1, 1) for k in range(-2, 2)]
    oset = ObstacleSet(obstacles)
    starts = np.concatenate([rng.uniform(-8, 8, (60, 2)), rng.integers(-3, 4, (30, 2)).astype(float)])
    ends = np.concatenate([rng.uniform(-8, 8, (60, 2)), rng.integers(-3, 4, (30, 2)).astype(float)])
    expected = np.any([o.segments_intersect(starts, ends) for o in obstacles], axis=0)
    assert np.array_equal(oset.segments_hit(starts, ends), expected)
    assert np.array_equal(segments_hit_any(obstacles, starts, ends), expected)
    for k in range(5):
        assert segment_hits_any(obstacles, starts[k], ends[k]) == expected[k]
        assert segment_hits_any(oset, starts[k], ends[k]) == expected[k]
    pts = rng.uniform(-8, 8, (100, 2))
    assert np.array_equal(oset.contains_any(pts), np.any([o.contains(pts) for o in obstacles], axis=0))
    origin = rng.uniform(-8, 8, 2)
    angles = np.linspace(-np.pi, np.pi, 73)
    ray = np.min([o.ray_cast(origin, angles, 6.0) for o in obstacles], axis=0)
    assert np.allclose(oset.ray_cast(origin, angles, 6.0), ray, equal_nan=False)
    unit = oset.ray_cast_unit(origin, np.cos(angles), np.sin(angles), 6.0)
    assert np.array_equal(unit, oset.ray_cast(origin, angles, 6.0))
    circles = [o for o in obstacles if isinstance(o, Circle)]
    discs = [(c.center_x_m, c.center_y_m, c.radius_m) for c in circles]
    assert np.array_equal(
        discs_ray_cast(discs, origin, np.cos(angles), np.sin(angles), 6.0),
        ObstacleSet(circles).ray_cast(origin, angles, 6.0),
    )


def test_padded_halfplanes_mark_the_same_interiors() -> None:
    obstacles = [SQUARE, Circle(5.0, 5.0, 1.0), ConvexPolygon(np.array([[0, 3], [2, 3], [1, 4]]))]
    hp = ObstacleSet(obstacles).halfplanes_padded(n_sides=8)
    assert hp.shape == (3, 8, 3)
    pts = np.random.default_rng(1).uniform(-1, 7, (500, 2))
    inside = np.all(np.einsum("nj,kej->nke", pts, hp[..., :2]) + hp[..., 2] < 0, axis=2)  # (N, K)
    assert np.array_equal(inside[:, 0], SQUARE.contains(pts, tol_m=0.0))
    assert np.array_equal(inside[:, 1], Circle(5.0, 5.0, 1.0).as_polygon(8).contains(pts, tol_m=0.0))
    assert np.array_equal(inside[:, 2], obstacles[2].contains(pts, tol_m=0.0))


def test_empty_obstacle_set() -> None:
    oset = ObstacleSet([])
    assert len(oset) == 0
    assert oset.segments_hit(np.zeros((3, 2)), np.ones((3, 2))).tolist() == [False] * 3
    assert np.isinf(oset.ray_cast(np.zeros(2), np.zeros(4), 5.0)).all()


# --- grid decomposition ----------------------------------------------------------------------


def greedy_reference(blocked: np.ndarray) -> list[tuple[int, int, int, int]]:
    """The cell-by-cell greedy: extend along the row over uncovered blocked cells, then grow down."""
    height, width = blocked.shape
    covered = np.zeros_like(blocked)
    out = []
    for r in range(height):
        for c in range(width):
            if blocked[r, c] and not covered[r, c]:
                c1 = c
                while c1 < width and blocked[r, c1] and not covered[r, c1]:
                    c1 += 1
                r1 = r + 1
                while r1 < height and (blocked[r1, c:c1] & ~covered[r1, c:c1]).all():
                    r1 += 1
                covered[r:r1, c:c1] = True
                out.append((c, r, c1, r1))
    return out


def assert_exact_disjoint_cover(blocked: np.ndarray, rects: list[tuple[int, int, int, int]]) -> None:
    count = np.zeros(blocked.shape, dtype=np.int64)
    for c0, r0, c1, r1 in rects:
        assert 0 <= c0 < c1 <= blocked.shape[1] and 0 <= r0 < r1 <= blocked.shape[0]
        count[r0:r1, c0:c1] += 1
    assert count.max(initial=0) <= 1, "rectangles overlap"
    assert np.array_equal(count == 1, blocked), "rectangles do not cover exactly the blocked cells"


@given(arrays(np.bool_, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_decomposition_covers_exactly_and_matches_the_greedy(blocked: np.ndarray) -> None:
    rects = decompose_rectangles(blocked)
    assert_exact_disjoint_cover(blocked, rects)
    assert rects == greedy_reference(blocked)


def test_decomposition_merges_blocks_and_handles_empty() -> None:
    b = np.zeros((6, 8), dtype=bool)
    assert decompose_rectangles(b) == []
    b[1:4, 2:7] = True
    b[5, :] = True
    assert decompose_rectangles(b) == [(2, 1, 7, 4), (0, 5, 8, 6)]
    with pytest.raises(ValueError):
        decompose_rectangles(np.zeros(3, dtype=bool))


def test_decomposition_of_a_large_map_is_fast_enough() -> None:
    # the size of the nav2 warehouse map; timed for information only
    rng = np.random.default_rng(3)
    blocked = np.zeros((1674, 1006), dtype=bool)
    for _ in range(3000):
        r, c = rng.integers(0, 1674), rng.integers(0, 1006)
        blocked[r : r + rng.integers(1, 40), c : c + rng.integers(1, 40)] = True
    blocked |= rng.random(blocked.shape) < 0.002
    t0 = time.perf_counter()
    rects = decompose_rectangles(blocked)
    elapsed = time.perf_counter() - t0
    logging.getLogger(__name__).info(
        "decomposed 1674 x 1006 into %d rectangles in %.3f s", len(rects), elapsed
    )
    assert_exact_disjoint_cover(blocked, rects)


def test_rectangles_to_polygons_coordinates() -> None:
    (poly,) = rectangles_to_polygons([(2, 1, 5, 3)], 0.5, -1.0, 10.0)
    assert poly.bounds() == (0.0, 10.5, 1.5, 11.5)
    assert poly.contains(np.array([[0.75, 11.0]])).all()


def test_diagonal_pinch_corners() -> None:
    b = np.zeros((3, 3), dtype=bool)
    b[0, 0] = b[1, 1] = True  # touch at corner (1, 1)
    b[2, 0] = True  # touches (1, 1)'s cell at corner (1, 2)
    assert sorted(map(tuple, diagonal_pinch_corners(b).tolist())) == [(1, 1), (1, 2)]
    b[0, 1] = True  # now (1, 1) has three blocked neighbours: no pinch
    assert sorted(map(tuple, diagonal_pinch_corners(b).tolist())) == [(1, 2)]


def test_ray_cast_dense_and_slab_paths_agree_with_the_pairwise_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The dense computation over the obstacles near the origin (slabs for axis-aligned boxes, Cyrus-Beck
    for other polygons, circles in closed form) gives the distances the per-ray pairing gives, also for
    origins on a box's edge line and rays along the axes."""
    import shared.geometry.shapes as shapes

    rng = np.random.default_rng(1)
    compared = 0
    for trial in range(150):
        obstacles: list[Circle | ConvexPolygon] = []
        for _ in range(int(rng.integers(1, 30))):
            kind = int(rng.integers(0, 3))
            x, y = rng.uniform(-10, 10, 2)
            if kind == 0:
                w, h = rng.uniform(0.1, 4, 2)
                obstacles.append(ConvexPolygon.rectangle(x, y, x + w, y + h))
            elif kind == 1:
                obstacles.append(Circle(x, y, float(rng.uniform(0.1, 2))))
            else:
                turn = np.sort(rng.uniform(0.0, 2.0 * math.pi, 6))  # points on a circle: convex
                ring = np.stack([np.cos(turn), np.sin(turn)], axis=1) * rng.uniform(0.3, 2.0)
                obstacles.append(ConvexPolygon(ring + np.array([x, y])))
        oset = ObstacleSet(obstacles)
        origin = rng.uniform(-8, 8, 2)
        if trial % 5 == 0:  # on the line of a box's left edge
            origin = np.array([obstacles[0].bounds()[0], rng.uniform(-8, 8)])
        axes = [0.0, math.pi / 2, math.pi, -math.pi / 2]
        angles = np.concatenate([rng.uniform(-math.pi, math.pi, 100), axes])
        dense = oset.ray_cast(origin, angles, 5.0)
        with monkeypatch.context() as m:
            m.setattr(shapes, "_DENSE_RAYS_MAX", 0)
            pairwise = oset.ray_cast(origin, angles, 5.0)
        assert np.array_equal(np.isfinite(dense), np.isfinite(pairwise))
        hit = np.isfinite(dense)
        np.testing.assert_allclose(dense[hit], pairwise[hit], atol=1e-12)
        compared += int(hit.sum())
    assert compared > 1000  # the rays did hit things
