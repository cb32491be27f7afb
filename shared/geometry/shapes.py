"""Many obstacles packed for batched collision queries (`ObstacleSet`), and the one-call segment tests
over a list of obstacles, which the planner, the simulator's range sensor and the penalty network share.

The shapes themselves live in `convex`, the numeric kernels in `primitives` and the set-free ray casts in
`raycast`; their public names are importable from here as well. Points are metres in the map frame; a
boundary is not part of an obstacle's interior (see `convex`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import numpy.typing as npt

from shared.geometry.convex import DEFAULT_CORNER_STEP_RAD, TOL_M, Circle, ConvexPolygon, Obstacle, is_box
from shared.geometry.primitives import (
    BoolArray,
    FloatArray,
    as_point,
    as_points,
    check_range,
    circle_ray,
    clip_closed_entry,
    clip_open,
)
from shared.geometry.raycast import DENSE_RAYS_MAX as _DENSE_RAYS_MAX
from shared.geometry.raycast import (
    box_distance_le,
    box_distances,
    boxes_ray_cast,
    discs_ray,
    discs_ray_cast,
    slab_ray,
)

__all__ = [
    "DEFAULT_CORNER_STEP_RAD",
    "TOL_M",
    "Circle",
    "ConvexPolygon",
    "Obstacle",
    "ObstacleSet",
    "as_points",
    "box_distances",
    "boxes_ray_cast",
    "discs_ray_cast",
    "is_box",
    "segment_hits_any",
    "segments_hit_any",
]

_PAIR_CHUNK = 1 << 16  # segment-polygon pairs per batch: bounds the (pairs, E_max) temporaries
_PAD_ROW = (0.0, 0.0, -1.0)  # 0·x + 0·y - 1 < 0 everywhere: a half-plane that constrains nothing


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
            hit[qi[clip_open(f0, g)]] = True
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
        check_range(max_range_m)
        o = as_point(origin, "origin")
        k = len(dir_x)
        out = np.full(k, np.inf)
        reach_m = max_range_m + 2.0 * tol_m
        none = np.zeros(0, dtype=np.intp)
        polys = (
            np.flatnonzero(box_distance_le(self._poly_bounds, o, reach_m)) if len(self._poly_bounds) else none
        )
        circles = (
            np.flatnonzero(box_distance_le(self._circle_bounds, o, reach_m))
            if len(self._circle_bounds)
            else none
        )
        if len(polys) and k * len(polys) * self._poly_hp.shape[1] <= _DENSE_RAYS_MAX:
            boxes = polys[self._poly_is_box[polys]]
            if len(boxes):
                out = np.minimum(out, slab_ray(o, dir_x, dir_y, self._poly_bounds[boxes], tol_m, max_range_m))
                polys = polys[~self._poly_is_box[polys]]
        if len(circles) and k * len(circles) <= _DENSE_RAYS_MAX:
            out = np.minimum(out, discs_ray(o, dir_x, dir_y, self._circles[circles], tol_m, max_range_m))
            circles = circles[:0]
        if not len(polys) and not len(circles):
            return out
        d = np.stack([dir_x, dir_y], axis=1)  # (K, 2)
        if len(polys) and k * len(polys) * self._poly_hp.shape[1] <= _DENSE_RAYS_MAX:
            hp = self._poly_hp[polys]  # (P, E, 3)
            f0 = (hp[..., :2] @ o + (hp[..., 2] - tol_m)).T  # (E, P): at the origin
            g = np.einsum("kj,pej->ekp", d, hp[..., :2])  # (E, K, P): along each ray
            out = np.minimum(out, clip_closed_entry(f0[:, None, :], g, max_range_m, axis=0).min(axis=1))
            polys = polys[:0]
        end = o + max_range_m * d
        lo, hi = np.minimum(o, end) - tol_m, np.maximum(o, end) + tol_m
        for qi, oi in self._candidate_pairs(lo, hi, self._poly_bounds[polys], strict=False):
            hp = self._poly_hp[polys[oi]]
            f0 = hp[..., :2] @ o + (hp[..., 2] - tol_m)
            g = np.einsum("pj,pej->pe", d[qi], hp[..., :2])
            np.minimum.at(out, qi, clip_closed_entry(f0, g, max_range_m))
        for qi, oi in self._candidate_pairs(lo, hi, self._circle_bounds[circles], strict=False):
            c = self._circles[circles[oi]]
            np.minimum.at(out, qi, circle_ray(o - c[:, :2], d[qi], c[:, 2] + tol_m, max_range_m))
        return out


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
    pa, pb = as_point(a, "a"), as_point(b, "b")
    if isinstance(obstacles, ObstacleSet):
        return bool(obstacles.segments_hit(pa[None], pb[None], tol_m=tol_m)[0])
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    for ob in obstacles:
        x0, y0, x1, y1 = ob.bounds()
        boxes_overlap = lo[0] < x1 and hi[0] > x0 and lo[1] < y1 and hi[1] > y0
        if boxes_overlap and ob.intersects_segment(pa, pb, tol_m=tol_m):
            return True
    return False
