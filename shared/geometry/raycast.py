"""Ray casts against many discs or axis-aligned boxes at once, without building an `ObstacleSet`: the
dense kernels the set's own ray cast uses, and the entry points for shapes that change every tick."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from shared.geometry.convex import TOL_M
from shared.geometry.primitives import BoolArray, FloatArray, as_point, check_range, circle_ray_xy

DENSE_RAYS_MAX = 1 << 17  # rays × obstacle edges computed densely in one ray cast (bounds temporaries)


def slab_ray(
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


def discs_ray(
    o: FloatArray, dir_x: FloatArray, dir_y: FloatArray, discs: FloatArray, tol_m: float, max_t: float
) -> FloatArray:
    """(K,) distance along each unit direction (K,) from `o` (2,) to the nearest of the closed discs
    `discs` (C, 3) rows (x, y, r), each grown by `tol_m`: one (C, K) plane per block of discs."""
    out = np.full(len(dir_x), np.inf)
    block = max(1, DENSE_RAYS_MAX // max(1, len(dir_x)))
    for c0 in range(0, len(discs), block):
        c = discs[c0 : c0 + block]
        rel = o - c[:, :2]  # (C, 2)
        dist = circle_ray_xy(rel[:, 0:1], rel[:, 1:2], dir_x, dir_y, c[:, 2:3] + tol_m, max_t)  # (C, K)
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
    check_range(max_range_m)
    c = np.asarray(discs, dtype=np.float64).reshape(-1, 3)
    return discs_ray(as_point(origin, "origin"), dir_x, dir_y, c, tol_m, max_range_m)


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
    check_range(max_range_m)
    o = as_point(origin, "origin")
    b = np.asarray(bounds, dtype=np.float64).reshape(-1, 4)
    b = b[box_distance_le(b, o, max_range_m + 2.0 * tol_m)]
    if not len(b):
        return np.full(len(dir_x), np.inf)
    return slab_ray(o, dir_x, dir_y, b, tol_m, max_range_m)


def box_distances(bounds: FloatArray, x_m: float, y_m: float) -> FloatArray:
    """(O,) distance from the point to each box (O, 4) [xmin, ymin, xmax, ymax] (0 inside): a lower
    bound of the distance to the obstacle it bounds."""
    dx = np.maximum(np.maximum(bounds[:, 0] - x_m, x_m - bounds[:, 2]), 0.0)
    dy = np.maximum(np.maximum(bounds[:, 1] - y_m, y_m - bounds[:, 3]), 0.0)
    return np.asarray(np.hypot(dx, dy), dtype=np.float64)


def box_distance_le(bounds: FloatArray, point: FloatArray, limit_m: float) -> BoolArray:
    """(O,) whether each box (O, 4) lies within `limit_m` of the point (2,)."""
    return np.asarray(box_distances(bounds, float(point[0]), float(point[1])) <= limit_m, dtype=np.bool_)
