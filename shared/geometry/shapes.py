"""Convex obstacle shapes (circles and convex polygons) and the collision queries that the planner, the
simulator's range sensor and the penalty network share.

Points are metres in the map frame. An obstacle's boundary is not part of its interior: a path may touch a
boundary or slide along an edge, but may not pass through the interior. Interior tests use a tolerance
`tol_m` (default `TOL_M` = 1e-9 m): a point counts as inside only when it lies more than `tol_m` inside
the boundary, so a segment computed to touch a corner is not turned into a collision by rounding.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.float64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]

TOL_M = 1e-9
"""Default interior tolerance in metres (see the module docstring)."""

DEFAULT_CORNER_STEP_RAD = math.pi / 8
"""Default largest angle one corner segment of `ConvexPolygon.inflated` spans."""

_PAIR_CHUNK = 1 << 16  # segment-polygon pairs per batch: bounds the (pairs, E_max) temporaries
_DENSE_RAYS_MAX = 1 << 17  # rays × obstacle edges computed densely in one ray cast (bounds temporaries)
_PAD_ROW = (0.0, 0.0, -1.0)  # 0·x + 0·y - 1 < 0 everywhere: a half-plane that constrains nothing


def as_points(points: npt.ArrayLike, name: str = "points") -> FloatArray:
    """(N, 2) float64 copy-free view of `points`; a single (2,) point becomes (1, 2)."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.shape == (2,):
        arr = arr.reshape(1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    return arr


def _as_point(point: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(point, dtype=np.float64)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {arr.shape}")
    return arr


def _directions(angles_rad: npt.ArrayLike) -> FloatArray:
    """(K,) angles -> (K, 2) unit direction vectors."""
    ang = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)


def _check_range(max_range_m: float) -> None:
    if not max_range_m >= 0:
        raise ValueError(f"max_range_m must be >= 0, got {max_range_m}")


def _point_segment_distance(points: FloatArray, starts: FloatArray, ends: FloatArray) -> FloatArray:
    """Distance of every point to every segment: points (N, 2), segments (E, 2) -> (N, E) metres."""
    d = ends - starts  # (E, 2)
    dd = np.einsum("ij,ij->i", d, d)  # (E,)
    rel = points[:, None, :] - starts[None, :, :]  # (N, E, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dd > 0, np.einsum("nej,ej->ne", rel, d) / dd, 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = starts[None, :, :] + t[..., None] * d[None, :, :]
    return np.asarray(np.linalg.norm(points[:, None, :] - closest, axis=2), dtype=np.float64)


def _clip_open(f0: FloatArray, g: FloatArray) -> BoolArray:
    """Whether {t ∈ [0, 1] : f0 + t·g < 0 for every row} is non-empty (Cyrus–Beck, open half-planes).

    f0, g: (..., E) values of the half-plane functions at the segment start and their change along the
    segment. Returns (...,) bool.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = -f0 / g
    lo = np.max(np.where(g < 0, ratio, -np.inf), axis=-1)
    hi = np.min(np.where(g > 0, ratio, np.inf), axis=-1)
    parallel_ok = np.all(np.where(g == 0, f0 < 0, True), axis=-1)
    return np.asarray(parallel_ok & (lo < hi) & (lo < 1.0) & (hi > 0.0), dtype=np.bool_)


def _clip_closed_entry(f0: FloatArray, g: FloatArray, max_t: float, *, axis: int = -1) -> FloatArray:
    """Smallest t ∈ [0, max_t] with f0 + t·g <= 0 for every row, or inf (closed half-planes).

    f0: (..., E) half-plane values at the ray origin, g: (..., E) their rate along a unit direction (the
    rows along `axis`: a leading axis reduces much faster in numpy than a short trailing one).
    Returns (...,) distances in the units of t.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = -f0 / g
    enter = np.maximum(np.max(np.where(g < 0, ratio, -np.inf), axis=axis), 0.0)
    leave = np.minimum(np.min(np.where(g > 0, ratio, np.inf), axis=axis), max_t)
    parallel_ok = np.all(np.where(g == 0, f0 <= 0, True), axis=axis)
    hit = parallel_ok & (enter <= leave)
    return np.asarray(np.where(hit, enter, np.inf), dtype=np.float64)


def _circle_ray(rel: FloatArray, d: FloatArray, radius: FloatArray, max_t: float) -> FloatArray:
    """Distance along unit directions d (..., 2) from points at `rel` (..., 2) relative to circle centres
    to the closed discs of `radius` (...); 0 from inside, inf when the disc lies beyond `max_t` or
    misses. The leading shapes broadcast (rays × circles in one call)."""
    return _circle_ray_xy(rel[..., 0], rel[..., 1], d[..., 0], d[..., 1], radius, max_t)


def _circle_ray_xy(
    rel_x: FloatArray,
    rel_y: FloatArray,
    dir_x: FloatArray,
    dir_y: FloatArray,
    radius: FloatArray,
    max_t: float,
) -> FloatArray:
    """`_circle_ray` with the coordinates as separate arrays, which broadcast: (C, 1) centres against
    (K,) directions give a (C, K) plane that reduces fast over its leading axis."""
    b = dir_x * rel_x + dir_y * rel_y
    cc = rel_x**2 + rel_y**2 - radius**2
    disc = b * b - cc
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0) & (t >= 0) & (t <= max_t)
    return np.asarray(np.where(cc <= 0, 0.0, np.where(hit, t, np.inf)), dtype=np.float64)


@dataclass(frozen=True)
class Circle:
    """A disc of radius `radius_m` centred at (`center_x_m`, `center_y_m`), metres in the map frame."""

    center_x_m: float
    center_y_m: float
    radius_m: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.center_x_m, self.center_y_m, self.radius_m)):
            raise ValueError(f"circle parameters must be finite, got {self}")
        if self.radius_m <= 0:
            raise ValueError(f"radius_m must be > 0, got {self.radius_m}")

    @property
    def center(self) -> FloatArray:
        """(2,) centre in metres."""
        return np.array([self.center_x_m, self.center_y_m], dtype=np.float64)

    def contains(self, points: npt.ArrayLike, *, tol_m: float = TOL_M) -> BoolArray:
        """(N,) bool: the points (N, 2) lie strictly inside (more than `tol_m` inside the boundary)."""
        return np.asarray(self.signed_distance(points) < -tol_m, dtype=np.bool_)

    def signed_distance(self, points: npt.ArrayLike) -> FloatArray:
        """(N,) metres from the points (N, 2) to the boundary; negative inside."""
        pts = as_points(points)
        return np.asarray(np.linalg.norm(pts - self.center, axis=1) - self.radius_m, dtype=np.float64)

    def intersects_segment(self, a: npt.ArrayLike, b: npt.ArrayLike, *, tol_m: float = TOL_M) -> bool:
        """True iff the segment a-b (each (2,) metres) passes through the interior (a tangent does not)."""
        return bool(self.segments_intersect(_as_point(a, "a")[None], _as_point(b, "b")[None], tol_m=tol_m)[0])

    def segments_intersect(
        self, starts: npt.ArrayLike, ends: npt.ArrayLike, *, tol_m: float = TOL_M
    ) -> BoolArray:
        """(S,) bool: which segments starts[i]-ends[i] (each (S, 2) metres) pass through the interior."""
        s, e = as_points(starts, "starts"), as_points(ends, "ends")
        if s.shape != e.shape:
            raise ValueError(f"starts {s.shape} and ends {e.shape} differ in shape")
        dist = _point_segment_distance(self.center[None], s, e)[0] if len(s) else np.empty(0)
        return np.asarray(dist < self.radius_m - tol_m, dtype=np.bool_)

    def ray_cast(
        self, origin: npt.ArrayLike, angles_rad: npt.ArrayLike, max_range_m: float, *, tol_m: float = TOL_M
    ) -> FloatArray:
        """(K,) metres along each ray (angles (K,) rad from `origin` (2,)) to the first point of the closed
        disc; inf when none lies within `max_range_m`; 0 when the origin is inside or on the boundary.
        Points within `tol_m` of the disc count, so a tangent ray reliably hits."""
        _check_range(max_range_m)
        o = _as_point(origin, "origin")
        d = _directions(angles_rad)
        rel = np.broadcast_to(o - self.center, d.shape)
        return _circle_ray(rel, d, np.full(len(d), self.radius_m + tol_m), max_range_m)

    def inflated(self, radius_m: float) -> Circle:
        """The Minkowski sum with a disc of `radius_m` >= 0 (exact for a circle)."""
        if not radius_m >= 0:
            raise ValueError(f"inflation radius_m must be >= 0, got {radius_m}")
        return Circle(self.center_x_m, self.center_y_m, self.radius_m + radius_m)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) in metres."""
        r = self.radius_m
        return (self.center_x_m - r, self.center_y_m - r, self.center_x_m + r, self.center_y_m + r)

    def as_polygon(self, n_sides: int = 16) -> ConvexPolygon:
        """The circumscribed regular `n_sides`-gon (it contains the disc; its edges touch the circle)."""
        if n_sides < 3:
            raise ValueError(f"n_sides must be >= 3, got {n_sides}")
        # Vertices sit between the edge normals at angles 2πk/n, at distance r / cos(π/n).
        ang = 2 * np.pi * (np.arange(n_sides) + 0.5) / n_sides
        rv = self.radius_m / math.cos(math.pi / n_sides)
        verts = np.stack([self.center_x_m + rv * np.cos(ang), self.center_y_m + rv * np.sin(ang)], axis=1)
        return ConvexPolygon(verts)

    def halfplanes(self, n_sides: int = 16) -> FloatArray:
        """(n_sides, 3) rows [a, b, c] of the circumscribed regular n-gon's edges, unit normals (a, b)
        pointing outward: a·x + b·y + c < 0 for all rows strictly inside (so inside the disc)."""
        if n_sides < 3:
            raise ValueError(f"n_sides must be >= 3, got {n_sides}")
        ang = 2 * np.pi * np.arange(n_sides) / n_sides
        a, b = np.cos(ang), np.sin(ang)
        c = -(a * self.center_x_m + b * self.center_y_m) - self.radius_m
        return np.stack([a, b, c], axis=1)


def _halfplanes_of(vertices: FloatArray) -> FloatArray:
    """(E, 3) outward unit-normal half-planes of the CCW polygon `vertices` (E, 2).

    Edge i runs from vertex i to vertex i+1."""
    e = np.roll(vertices, -1, axis=0) - vertices
    length = np.linalg.norm(e, axis=1)
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / length[:, None]
    c = -np.einsum("ij,ij->i", n, vertices)
    hp = np.asarray(np.concatenate([n, c[:, None]], axis=1) + 0.0, dtype=np.float64)  # -0.0 becomes 0.0
    hp.setflags(write=False)
    return hp


def _normalise_convex(vertices: npt.ArrayLike) -> FloatArray:
    """Validate a convex polygon and return its vertices (N, 2) counter-clockwise, without duplicate or
    collinear vertices. Raises ValueError with the reason."""
    v = np.array(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2:
        raise ValueError(f"polygon vertices must have shape (N, 2), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("polygon vertices must be finite")
    scale = max(float(np.ptp(v, axis=0).max()) if len(v) else 0.0, 1e-300)
    # Drop repeated consecutive vertices, including a closing copy of the first.
    if len(v):
        distinct = np.linalg.norm(v - np.roll(v, -1, axis=0), axis=1) > 1e-12 * scale
        v = v[distinct] if distinct.any() else v[:1]
    if len(v) < 3:
        raise ValueError(f"a polygon needs at least 3 distinct vertices, got {len(v)}")
    x, y = v[:, 0], v[:, 1]
    area2 = float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if abs(area2) <= 1e-12 * scale * scale:
        spread = np.linalg.svd(v - v.mean(axis=0), compute_uv=False)
        if spread[1] <= 1e-12 * scale * len(v):
            raise ValueError("polygon vertices are collinear (zero area)")
        raise ValueError("polygon is self-intersecting (zero signed area)")
    if area2 < 0:
        v = v[::-1].copy()
    while True:
        e_in = v - np.roll(v, 1, axis=0)  # edge arriving at each vertex
        e_out = np.roll(v, -1, axis=0) - v  # edge leaving it
        cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
        dot = np.einsum("ij,ij->i", e_in, e_out)
        norms = np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1)
        flat = np.abs(cross) <= 1e-12 * norms
        if np.any(flat & (dot < 0)):
            raise ValueError(
                f"polygon is not convex: it folds back at vertex {int(np.argmax(flat & (dot < 0)))}"
            )
        if not flat.any():
            break
        v = v[~flat]
        if len(v) < 3:
            raise ValueError("polygon vertices are collinear (zero area)")
    if np.any(cross < 0):
        raise ValueError(f"polygon is not convex: it turns clockwise at vertex {int(np.argmax(cross < 0))}")
    turning = float(np.sum(np.arctan2(cross, dot)))
    if abs(turning - 2 * np.pi) > 1e-6:
        raise ValueError(f"polygon is self-intersecting (turns {turning / (2 * np.pi):.2f} times)")
    return v


@dataclass(frozen=True, eq=False)
class ConvexPolygon:
    """A convex polygon in metres in the map frame.

    vertices: (N, 2), N >= 3, counter-clockwise, without repeated or collinear vertices (the constructor
    normalises the order and drops such vertices, and raises ValueError for a non-convex, self-intersecting
    or degenerate input). Edge i runs from vertex i to vertex i+1 (mod N). Equality compares vertices.
    """

    vertices: FloatArray
    _halfplanes: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        v = _normalise_convex(self.vertices)
        v.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "_halfplanes", _halfplanes_of(v))

    @classmethod
    def _trusted(cls, vertices: FloatArray) -> ConvexPolygon:
        """Build from vertices already known to be a valid CCW convex polygon (skips validation)."""
        obj = object.__new__(cls)
        v = np.array(vertices, dtype=np.float64)
        v.setflags(write=False)
        object.__setattr__(obj, "vertices", v)
        object.__setattr__(obj, "_halfplanes", _halfplanes_of(v))
        return obj

    @classmethod
    def rectangle(cls, x0_m: float, y0_m: float, x1_m: float, y1_m: float) -> ConvexPolygon:
        """The axis-aligned rectangle with opposite corners (x0, y0) and (x1, y1) in metres (any order)."""
        xa, xb = sorted((float(x0_m), float(x1_m)))
        ya, yb = sorted((float(y0_m), float(y1_m)))
        if not all(math.isfinite(v) for v in (xa, xb, ya, yb)):
            raise ValueError("rectangle corners must be finite")
        if not (xb > xa and yb > ya):
            raise ValueError(f"rectangle ({x0_m}, {y0_m})-({x1_m}, {y1_m}) has zero area")
        return cls._trusted(np.array([[xa, ya], [xb, ya], [xb, yb], [xa, yb]], dtype=np.float64))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ConvexPolygon):
            return NotImplemented
        return bool(np.array_equal(self.vertices, other.vertices))

    def __hash__(self) -> int:
        return hash(self.vertices.tobytes())

    def halfplanes(self) -> FloatArray:
        """(E, 3) rows [a, b, c], one per edge, (a, b) the outward unit normal:
        a·x + b·y + c < 0 for every row exactly when (x, y) is strictly inside; the value is the signed
        distance to that edge's line in metres. Read-only."""
        return self._halfplanes

    def contains(self, points: npt.ArrayLike, *, tol_m: float = TOL_M) -> BoolArray:
        """(N,) bool: the points (N, 2) lie strictly inside (more than `tol_m` from every edge line)."""
        pts = as_points(points)
        hp = self._halfplanes
        h = pts @ hp[:, :2].T + hp[:, 2]
        return np.asarray(np.all(h < -tol_m, axis=1), dtype=np.bool_)

    def signed_distance(self, points: npt.ArrayLike) -> FloatArray:
        """(N,) Euclidean distance in metres from the points (N, 2) to the boundary; negative inside."""
        pts = as_points(points)
        hp = self._halfplanes
        h_max = np.max(pts @ hp[:, :2].T + hp[:, 2], axis=1)
        inside = h_max <= 0
        out = h_max.copy()  # inside a convex polygon the nearest edge line is the nearest edge
        if (~inside).any():
            v = self.vertices
            d = _point_segment_distance(pts[~inside], v, np.roll(v, -1, axis=0))
            out[~inside] = d.min(axis=1)
        return np.asarray(out, dtype=np.float64)

    def intersects_segment(self, a: npt.ArrayLike, b: npt.ArrayLike, *, tol_m: float = TOL_M) -> bool:
        """True iff the segment a-b (each (2,) metres) passes through the interior; touching a corner or
        sliding along an edge is not an intersection."""
        return bool(self.segments_intersect(_as_point(a, "a")[None], _as_point(b, "b")[None], tol_m=tol_m)[0])

    def segments_intersect(
        self, starts: npt.ArrayLike, ends: npt.ArrayLike, *, tol_m: float = TOL_M
    ) -> BoolArray:
        """(S,) bool: which segments starts[i]-ends[i] (each (S, 2) metres) pass through the interior."""
        s, e = as_points(starts, "starts"), as_points(ends, "ends")
        if s.shape != e.shape:
            raise ValueError(f"starts {s.shape} and ends {e.shape} differ in shape")
        hp = self._halfplanes
        f0 = s @ hp[:, :2].T + (hp[:, 2] + tol_m)  # shrink by tol_m: the open interior less a sliver
        g = (e - s) @ hp[:, :2].T
        return _clip_open(f0, g)

    def ray_cast(
        self, origin: npt.ArrayLike, angles_rad: npt.ArrayLike, max_range_m: float, *, tol_m: float = TOL_M
    ) -> FloatArray:
        """(K,) metres along each ray (angles (K,) rad from `origin` (2,)) to the first point of the closed
        polygon; inf when none lies within `max_range_m`; 0 when the origin is inside or on the boundary.
        Points within `tol_m` of the polygon count, so a ray through a corner reliably hits."""
        _check_range(max_range_m)
        o = _as_point(origin, "origin")
        d = _directions(angles_rad)
        hp = self._halfplanes
        f0 = np.broadcast_to(hp[:, :2] @ o + (hp[:, 2] - tol_m), (len(d), len(hp)))
        g = d @ hp[:, :2].T
        return _clip_closed_entry(f0, g, max_range_m)

    def inflated(
        self, radius_m: float, *, max_corner_step_rad: float = DEFAULT_CORNER_STEP_RAD
    ) -> ConvexPolygon:
        """A convex polygon containing the Minkowski sum of this polygon with a disc of `radius_m` >= 0.

        Each edge is offset outward by `radius_m`; each corner's arc is replaced by k = ceil(α / step)
        segments tangent to it (α the exterior angle, step = `max_corner_step_rad`), so every edge of the
        result supports the true Minkowski sum and the result contains it. The result overshoots the true
        sum by at most radius_m · (1 / cos(step / 2) - 1), about 1.97 % of `radius_m` at the default
        step of π/8 (22.5°), at the corner vertices; along the offset edges it is exact.
        """
        if not radius_m >= 0:
            raise ValueError(f"inflation radius_m must be >= 0, got {radius_m}")
        if not 0 < max_corner_step_rad <= math.pi / 2:
            raise ValueError(f"max_corner_step_rad must be in (0, π/2], got {max_corner_step_rad}")
        if radius_m == 0:
            return self
        v = self.vertices
        normal_angle = np.arctan2(self._halfplanes[:, 1], self._halfplanes[:, 0])  # edge i: v_i -> v_i+1
        out: list[FloatArray] = []
        for i in range(len(v)):
            a_in = normal_angle[i - 1]  # the edge arriving at vertex i
            alpha = float((normal_angle[i] - a_in) % (2 * np.pi))  # exterior angle, in (0, π)
            k = max(1, math.ceil(alpha / max_corner_step_rad - 1e-12))
            step = alpha / k
            ang = a_in + (np.arange(k) + 0.5) * step
            reach = radius_m / math.cos(step / 2)  # where consecutive tangent lines meet
            out.append(v[i] + reach * np.stack([np.cos(ang), np.sin(ang)], axis=1))
        return ConvexPolygon(np.concatenate(out, axis=0))

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) in metres."""
        lo, hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


Obstacle: TypeAlias = Circle | ConvexPolygon
"""Any obstacle shape."""


class ObstacleSet:
    """Many obstacles packed into arrays for batched queries with bounding-box culling.

    Build it once per obstacle list and reuse it: polygons are padded to a common edge count
    (P, E_max, 3); circles are kept exact as (C, 3) [x, y, r].
    """

    def __init__(self, obstacles: Iterable[Obstacle]) -> None:
        self.obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        polys = [o for o in self.obstacles if isinstance(o, ConvexPolygon)]
        circles = [o for o in self.obstacles if isinstance(o, Circle)]
        e_max = max((len(p.vertices) for p in polys), default=3)
        hp = np.empty((len(polys), e_max, 3), dtype=np.float64)
        hp[:] = _PAD_ROW
        for k, p in enumerate(polys):
            hp[k, : len(p.vertices)] = p.halfplanes()
        self._poly_hp = hp
        self._poly_bounds = np.array([p.bounds() for p in polys], dtype=np.float64).reshape(-1, 4)
        # axis-aligned rectangles (a grid map's merged cells, the border): rays meet them by slabs
        self._poly_is_box = np.array([is_box(p) for p in polys], dtype=bool)
        self._circles = np.array(
            [(c.center_x_m, c.center_y_m, c.radius_m) for c in circles], dtype=np.float64
        ).reshape(-1, 3)
        self._circle_bounds = np.array([c.bounds() for c in circles], dtype=np.float64).reshape(-1, 4)

    def __len__(self) -> int:
        return len(self.obstacles)

    def halfplanes_padded(self, n_sides: int = 16) -> FloatArray:
        """(K, E_max, 3) half-planes [a, b, c] of all K obstacles in order (circles as their circumscribed
        `n_sides`-gon), for one penalty-network neuron per row. Rows past an obstacle's own E edges are
        [0, 0, -1], true everywhere, so "inside" is "all E_max rows < 0" for every obstacle alike."""
        rows = [o.halfplanes(n_sides) if isinstance(o, Circle) else o.halfplanes() for o in self.obstacles]
        e_max = max((len(r) for r in rows), default=3)
        out = np.empty((len(rows), e_max, 3), dtype=np.float64)
        out[:] = _PAD_ROW
        for k, r in enumerate(rows):
            out[k, : len(r)] = r
        return out

    @staticmethod
    def _candidate_pairs(
        lo: FloatArray, hi: FloatArray, bounds: FloatArray, *, strict: bool, pairs_per_block: int = 1 << 21
    ) -> Iterable[tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]]:
        """Yield (query index, obstacle index) arrays, at most `_PAIR_CHUNK` pairs at a time, of the
        queries (boxes lo, hi: (Q, 2)) and obstacles (`bounds`: (O, 4)) whose boxes overlap.

        strict: boxes that only touch do not count (right for interior tests)."""
        if len(bounds) == 0 or len(lo) == 0:
            return
        block = max(1, pairs_per_block // len(bounds))
        for q0 in range(0, len(lo), block):
            qlo, qhi = lo[q0 : q0 + block, None, :], hi[q0 : q0 + block, None, :]
            if strict:
                ov = (qlo < bounds[None, :, 2:]) & (qhi > bounds[None, :, :2])
            else:
                ov = (qlo <= bounds[None, :, 2:]) & (qhi >= bounds[None, :, :2])
            qi, oi = np.nonzero(ov.all(axis=2))
            for c0 in range(0, len(qi), _PAIR_CHUNK):
                yield qi[c0 : c0 + _PAIR_CHUNK] + q0, oi[c0 : c0 + _PAIR_CHUNK]

    def segments_hit(self, starts: npt.ArrayLike, ends: npt.ArrayLike, *, tol_m: float = TOL_M) -> BoolArray:
        """(S,) bool: which segments starts[i]-ends[i] (each (S, 2) metres) pass through the interior of
        any obstacle (touching boundaries is allowed)."""
        s, e = as_points(starts, "starts"), as_points(ends, "ends")
        if s.shape != e.shape:
            raise ValueError(f"starts {s.shape} and ends {e.shape} differ in shape")
        hit = np.zeros(len(s), dtype=bool)
        lo, hi = np.minimum(s, e), np.maximum(s, e)
        for qi, oi in self._candidate_pairs(lo, hi, self._poly_bounds, strict=True):
            hp = self._poly_hp[oi]  # (pairs, E_max, 3)
            f0 = np.einsum("pj,pej->pe", s[qi], hp[..., :2]) + hp[..., 2] + tol_m
            g = np.einsum("pj,pej->pe", e[qi] - s[qi], hp[..., :2])
            hit[qi[_clip_open(f0, g)]] = True
        for qi, oi in self._candidate_pairs(lo, hi, self._circle_bounds, strict=True):
            c = self._circles[oi]
            d = e[qi] - s[qi]
            dd = np.einsum("ij,ij->i", d, d)
            rel = c[:, :2] - s[qi]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.clip(np.where(dd > 0, np.einsum("ij,ij->i", rel, d) / dd, 0.0), 0.0, 1.0)
            dist = np.linalg.norm(s[qi] + t[:, None] * d - c[:, :2], axis=1)
            hit[qi[dist < c[:, 2] - tol_m]] = True
        return hit

    def contains_any(self, points: npt.ArrayLike, *, tol_m: float = TOL_M) -> BoolArray:
        """(N,) bool: which points (N, 2) lie strictly inside any obstacle."""
        pts = as_points(points)
        return self.segments_hit(pts, pts, tol_m=tol_m)

    def ray_cast(
        self, origin: npt.ArrayLike, angles_rad: npt.ArrayLike, max_range_m: float, *, tol_m: float = TOL_M
    ) -> FloatArray:
        """(K,) metres along each ray (angles (K,) rad from `origin` (2,)) to the nearest obstacle point
        (boundaries, and points within `tol_m` of them, count); inf when nothing lies within
        `max_range_m`; 0 from inside an obstacle.

        Only obstacles whose bounding box lies within reach of the origin are tested. When few are, every
        ray is tested against every one of them in one dense computation (a range sensor's case: a few
        hundred beams, a handful of obstacles around the robot); otherwise each ray is paired with the
        obstacles whose boxes overlap its own."""
        ang = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
        return self.ray_cast_unit(origin, np.cos(ang), np.sin(ang), max_range_m, tol_m=tol_m)

    def ray_cast_unit(
        self,
        origin: npt.ArrayLike,
        dir_x: FloatArray,
        dir_y: FloatArray,
        max_range_m: float,
        *,
        tol_m: float = TOL_M,
    ) -> FloatArray:
        """`ray_cast` along the unit directions (dir_x, dir_y), (K,) each (the cosines and sines of the
        angles), for a caller that casts the same rays into more than one set."""
        _check_range(max_range_m)
        o = _as_point(origin, "origin")
        k = len(dir_x)
        out = np.full(k, np.inf)
        reach_m = max_range_m + 2.0 * tol_m
        none = np.zeros(0, dtype=np.intp)
        polys = (
            np.flatnonzero(_box_distance_le(self._poly_bounds, o, reach_m))
            if len(self._poly_bounds)
            else none
        )
        circles = (
            np.flatnonzero(_box_distance_le(self._circle_bounds, o, reach_m))
            if len(self._circle_bounds)
            else none
        )
        if len(polys) and k * len(polys) * self._poly_hp.shape[1] <= _DENSE_RAYS_MAX:
            boxes = polys[self._poly_is_box[polys]]
            if len(boxes):
                out = np.minimum(
                    out, _slab_ray(o, dir_x, dir_y, self._poly_bounds[boxes], tol_m, max_range_m)
                )
                polys = polys[~self._poly_is_box[polys]]
        if len(circles) and k * len(circles) <= _DENSE_RAYS_MAX:
            out = np.minimum(out, _discs_ray(o, dir_x, dir_y, self._circles[circles], tol_m, max_range_m))
            circles = circles[:0]
        if not len(polys) and not len(circles):
            return out
        d = np.stack([dir_x, dir_y], axis=1)  # (K, 2)
        if len(polys) and k * len(polys) * self._poly_hp.shape[1] <= _DENSE_RAYS_MAX:
            hp = self._poly_hp[polys]  # (P, E, 3)
            f0 = (hp[..., :2] @ o + (hp[..., 2] - tol_m)).T  # (E, P): at the origin
            g = np.einsum("kj,pej->ekp", d, hp[..., :2])  # (E, K, P): along each ray
            out = np.minimum(out, _clip_closed_entry(f0[:, None, :], g, max_range_m, axis=0).min(axis=1))
            polys = polys[:0]
        end = o + max_range_m * d
        lo, hi = np.minimum(o, end) - tol_m, np.maximum(o, end) + tol_m
        for qi, oi in self._candidate_pairs(lo, hi, self._poly_bounds[polys], strict=False):
            hp = self._poly_hp[polys[oi]]
            f0 = hp[..., :2] @ o + (hp[..., 2] - tol_m)
            g = np.einsum("pj,pej->pe", d[qi], hp[..., :2])
            np.minimum.at(out, qi, _clip_closed_entry(f0, g, max_range_m))
        for qi, oi in self._candidate_pairs(lo, hi, self._circle_bounds[circles], strict=False):
            c = self._circles[circles[oi]]
            np.minimum.at(out, qi, _circle_ray(o - c[:, :2], d[qi], c[:, 2] + tol_m, max_range_m))
        return out


def is_box(polygon: ConvexPolygon) -> bool:
    """Whether the polygon is an axis-aligned rectangle (its 4 vertices are its bounding box's corners)."""
    v = polygon.vertices
    if len(v) != 4:
        return False
    x0, y0, x1, y1 = polygon.bounds()
    return bool(np.all((v[:, 0] == x0) | (v[:, 0] == x1)) and np.all((v[:, 1] == y0) | (v[:, 1] == y1)))


def _slab_ray(
    o: FloatArray, dir_x: FloatArray, dir_y: FloatArray, bounds: FloatArray, tol_m: float, max_t: float
) -> FloatArray:
    """(K,) distance along each unit direction (dir_x, dir_y) (K,) from `o` (2,) to the nearest of the
    closed boxes `bounds` (B, 4), each grown by `tol_m`; 0 from inside one, inf when none lies within
    `max_t`.

    Each slab side is a (B, K) plane of its own, reduced over its leading axis (numpy reduces a short
    trailing axis slowly)."""
    # the box sides relative to the origin, (B, 4): [x_lo, y_lo, x_hi, y_hi] − [o_x, o_y, o_x, o_y]
    # (np.concatenate: np.tile costs ten times as much)
    rel = (bounds + np.array([-tol_m, -tol_m, tol_m, tol_m])) - np.concatenate((o, o))
    if np.count_nonzero(dir_x) == len(dir_x) and np.count_nonzero(dir_y) == len(dir_y):
        inv_x, inv_y = 1.0 / dir_x, 1.0 / dir_y  # (K,)
        x_lo, x_hi = rel[:, 0:1] * inv_x, rel[:, 2:3] * inv_x  # (B, K): where the ray crosses each side
        y_lo, y_hi = rel[:, 1:2] * inv_y, rel[:, 3:4] * inv_y
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_x, inv_y = 1.0 / dir_x, 1.0 / dir_y  # ±inf along an axis the ray does not move on
            x_lo, x_hi = rel[:, 0:1] * inv_x, rel[:, 2:3] * inv_x
            y_lo, y_hi = rel[:, 1:2] * inv_y, rel[:, 3:4] * inv_y
        # a ray parallel to an axis from exactly on a side's line gives 0·inf = nan: on the closed side,
        # so that side bounds nothing (the slab holds the whole ray along that axis)
        for side, fill in ((x_lo, -np.inf), (x_hi, np.inf), (y_lo, -np.inf), (y_hi, np.inf)):
            side[np.isnan(side)] = fill
    enter = np.maximum(np.maximum(np.minimum(x_lo, x_hi), np.minimum(y_lo, y_hi)), 0.0)
    leave = np.minimum(np.minimum(np.maximum(x_lo, x_hi), np.maximum(y_lo, y_hi)), max_t)
    return np.asarray(np.where(enter <= leave, enter, np.inf).min(axis=0), dtype=np.float64)


def _discs_ray(
    o: FloatArray, dir_x: FloatArray, dir_y: FloatArray, discs: FloatArray, tol_m: float, max_t: float
) -> FloatArray:
    """(K,) distance along each unit direction (K,) from `o` (2,) to the nearest of the closed discs
    `discs` (C, 3) rows (x, y, r), each grown by `tol_m`: one (C, K) plane per block of discs."""
    out = np.full(len(dir_x), np.inf)
    block = max(1, _DENSE_RAYS_MAX // max(1, len(dir_x)))
    for c0 in range(0, len(discs), block):
        c = discs[c0 : c0 + block]
        rel = o - c[:, :2]  # (C, 2)
        dist = _circle_ray_xy(rel[:, 0:1], rel[:, 1:2], dir_x, dir_y, c[:, 2:3] + tol_m, max_t)  # (C, K)
        out = np.minimum(out, dist.min(axis=0))
    return out


def discs_ray_cast(
    discs: npt.ArrayLike,
    origin: npt.ArrayLike,
    dir_x: FloatArray,
    dir_y: FloatArray,
    max_range_m: float,
    *,
    tol_m: float = TOL_M,
) -> FloatArray:
    """(K,) metres along each ray from `origin` (2,) along the unit directions (dir_x, dir_y) (K,) each,
    to the nearest of the closed discs `discs` (C, 3) rows (x_m, y_m, radius_m); inf when none lies
    within `max_range_m`, 0 from inside one. The result of `ObstacleSet.ray_cast_unit` on the same
    `Circle`s, without building the set: for moving discs (other robots) that change every tick."""
    _check_range(max_range_m)
    c = np.asarray(discs, dtype=np.float64).reshape(-1, 3)
    return _discs_ray(_as_point(origin, "origin"), dir_x, dir_y, c, tol_m, max_range_m)


def boxes_ray_cast(
    bounds: npt.ArrayLike,
    origin: npt.ArrayLike,
    dir_x: FloatArray,
    dir_y: FloatArray,
    max_range_m: float,
    *,
    tol_m: float = TOL_M,
) -> FloatArray:
    """(K,) metres along each ray from `origin` (2,) along the unit directions (dir_x, dir_y) (K,) each,
    to the nearest of the closed axis-aligned boxes `bounds` (B, 4) rows [x_lo, y_lo, x_hi, y_hi] within
    reach of the origin; inf when none lies within `max_range_m`, 0 from inside one. The result of
    `ObstacleSet.ray_cast_unit` on the same rectangles (its dense path), without building the set."""
    _check_range(max_range_m)
    o = _as_point(origin, "origin")
    b = np.asarray(bounds, dtype=np.float64).reshape(-1, 4)
    b = b[_box_distance_le(b, o, max_range_m + 2.0 * tol_m)]
    if not len(b):
        return np.full(len(dir_x), np.inf)
    return _slab_ray(o, dir_x, dir_y, b, tol_m, max_range_m)


def box_distances(bounds: FloatArray, x_m: float, y_m: float) -> FloatArray:
    """(O,) distance from the point to each box (O, 4) [xmin, ymin, xmax, ymax] (0 inside): a lower
    bound of the distance to the obstacle it bounds."""
    dx = np.maximum(np.maximum(bounds[:, 0] - x_m, x_m - bounds[:, 2]), 0.0)
    dy = np.maximum(np.maximum(bounds[:, 1] - y_m, y_m - bounds[:, 3]), 0.0)
    return np.asarray(np.hypot(dx, dy), dtype=np.float64)


def _box_distance_le(bounds: FloatArray, point: FloatArray, limit_m: float) -> BoolArray:
    """(O,) whether each box (O, 4) lies within `limit_m` of the point (2,)."""
    return np.asarray(box_distances(bounds, float(point[0]), float(point[1])) <= limit_m, dtype=np.bool_)


def segments_hit_any(
    obstacles: Sequence[Obstacle] | ObstacleSet,
    starts: npt.ArrayLike,
    ends: npt.ArrayLike,
    *,
    tol_m: float = TOL_M,
) -> BoolArray:
    """(S,) bool: which segments starts[i]-ends[i] ((S, 2) metres each) pass through any obstacle's interior.

    Pass an `ObstacleSet` when querying the same obstacles repeatedly; a sequence is packed on each call.
    """
    oset = obstacles if isinstance(obstacles, ObstacleSet) else ObstacleSet(obstacles)
    return oset.segments_hit(starts, ends, tol_m=tol_m)


def segment_hits_any(
    obstacles: Sequence[Obstacle] | ObstacleSet,
    a: npt.ArrayLike,
    b: npt.ArrayLike,
    *,
    tol_m: float = TOL_M,
) -> bool:
    """True iff the segment a-b ((2,) metres each) passes through any obstacle's interior."""
    pa, pb = _as_point(a, "a"), _as_point(b, "b")
    if isinstance(obstacles, ObstacleSet):
        return bool(obstacles.segments_hit(pa[None], pb[None], tol_m=tol_m)[0])
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    for ob in obstacles:
        x0, y0, x1, y1 = ob.bounds()
        boxes_overlap = lo[0] < x1 and hi[0] > x0 and lo[1] < y1 and hi[1] > y0
        if boxes_overlap and ob.intersects_segment(pa, pb, tol_m=tol_m):
            return True
    return False
