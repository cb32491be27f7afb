"""The obstacle shapes: circles and convex polygons, each with its own collision queries.

Points are metres in the map frame. An obstacle's boundary is not part of its interior: a path may touch a
boundary or slide along an edge, but may not pass through the interior. Interior tests use a tolerance
`tol_m` (default `TOL_M` = 1e-9 m): a point counts as inside only when it lies more than `tol_m` inside
the boundary, so a segment computed to touch a corner is not turned into a collision by rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TypeAlias

import numpy as np
import numpy.typing as npt

from shared.geometry.primitives import (
    BoolArray,
    FloatArray,
    as_point,
    as_points,
    check_range,
    circle_ray,
    clip_closed_entry,
    clip_open,
    directions,
    point_segment_distance,
)

TOL_M = 1e-9
"""Default interior tolerance in metres (see the module docstring)."""

DEFAULT_CORNER_STEP_RAD = math.pi / 8
"""Default largest angle one corner segment of `ConvexPolygon.inflated` spans."""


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
        return bool(self.segments_intersect(as_point(a, "a")[None], as_point(b, "b")[None], tol_m=tol_m)[0])

    def segments_intersect(
        self, starts: npt.ArrayLike, ends: npt.ArrayLike, *, tol_m: float = TOL_M
    ) -> BoolArray:
        """(S,) bool: which segments starts[i]-ends[i] (each (S, 2) metres) pass through the interior."""
        s, e = as_points(starts, "starts"), as_points(ends, "ends")
        if s.shape != e.shape:
            raise ValueError(f"starts {s.shape} and ends {e.shape} differ in shape")
        dist = point_segment_distance(self.center[None], s, e)[0] if len(s) else np.empty(0)
        return np.asarray(dist < self.radius_m - tol_m, dtype=np.bool_)

    def ray_cast(
        self, origin: npt.ArrayLike, angles_rad: npt.ArrayLike, max_range_m: float, *, tol_m: float = TOL_M
    ) -> FloatArray:
        """(K,) metres along each ray (angles (K,) rad from `origin` (2,)) to the first point of the closed
        disc; inf when none lies within `max_range_m`; 0 when the origin is inside or on the boundary.
        Points within `tol_m` of the disc count, so a tangent ray reliably hits."""
        check_range(max_range_m)
        o = as_point(origin, "origin")
        d = directions(angles_rad)
        rel = np.broadcast_to(o - self.center, d.shape)
        return circle_ray(rel, d, np.full(len(d), self.radius_m + tol_m), max_range_m)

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
            d = point_segment_distance(pts[~inside], v, np.roll(v, -1, axis=0))
            out[~inside] = d.min(axis=1)
        return np.asarray(out, dtype=np.float64)

    def intersects_segment(self, a: npt.ArrayLike, b: npt.ArrayLike, *, tol_m: float = TOL_M) -> bool:
        """True iff the segment a-b (each (2,) metres) passes through the interior; touching a corner or
        sliding along an edge is not an intersection."""
        return bool(self.segments_intersect(as_point(a, "a")[None], as_point(b, "b")[None], tol_m=tol_m)[0])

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
        return clip_open(f0, g)

    def ray_cast(
        self, origin: npt.ArrayLike, angles_rad: npt.ArrayLike, max_range_m: float, *, tol_m: float = TOL_M
    ) -> FloatArray:
        """(K,) metres along each ray (angles (K,) rad from `origin` (2,)) to the first point of the closed
        polygon; inf when none lies within `max_range_m`; 0 when the origin is inside or on the boundary.
        Points within `tol_m` of the polygon count, so a ray through a corner reliably hits."""
        check_range(max_range_m)
        o = as_point(origin, "origin")
        d = directions(angles_rad)
        hp = self._halfplanes
        f0 = np.broadcast_to(hp[:, :2] @ o + (hp[:, 2] - tol_m), (len(d), len(hp)))
        g = d @ hp[:, :2].T
        return clip_closed_entry(f0, g, max_range_m)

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


def is_box(polygon: ConvexPolygon) -> bool:
    """Whether the polygon is an axis-aligned rectangle (its 4 vertices are its bounding box's corners)."""
    v = polygon.vertices
    if len(v) != 4:
        return False
    x0, y0, x1, y1 = polygon.bounds()
    return bool(np.all((v[:, 0] == x0) | (v[:, 0] == x1)) and np.all((v[:, 1] == y0) | (v[:, 1] == y1)))
