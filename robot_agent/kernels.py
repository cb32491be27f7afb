"""Compiled (numba) inner loops of a robot's tick, and their numpy twins.

A process that simulates 50 robots ticks each of them 10-20 times a second, and every tick asks a few
small questions of arrays of about 180 elements: where the range sensor's beams end (`ray_cast_boxes_discs`),
which scan points lie in a swept corridor (`in_corridor`, `corridors_free`, the behaviours), where the robot
projects on its path (`project_on_segments`, the tracker), and which hits the map explains
(`on_blocked_cells`, the evidence filter). In numpy each question is a dozen array operations whose call
overhead outweighs their arithmetic; compiled with numba each is one loop.

Each kernel computes what its numpy twin (`numpy_*` below, the code the robot ran before) computes, the
same operations in the same order with no fused multiply-adds (`math.cos`/`math.sin` are the C
library's, as numpy's are here), so results and decisions are bit-equal: tests/test_kernels.py checks
each pair on random inputs, and `edgefleet bench tick` checks whole fleets tick by tick while it times
them. Callers use the module's attributes (`kernels.in_corridor(...)`), so `numpy_twins()` can put the
twins in their place.

The first call of a kernel compiles it (about a second each) and caches the machine code in
`__pycache__` beside this file (numba's `cache=True`; `NUMBA_CACHE_DIR` moves it), so later processes
load it in milliseconds; `warm_up()` does that before a control loop starts.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Iterator

import numba
import numpy as np
import numpy.typing as npt

from shared.geometry.shapes import boxes_ray_cast, discs_ray_cast

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

# ---- the range sensor's ray cast -------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ray_cast(
    ox: float,
    oy: float,
    dir_x: FloatArray,
    dir_y: FloatArray,
    boxes: FloatArray,
    discs: FloatArray,
    tol_m: float,
    max_t: float,
    reach_m: float,
) -> FloatArray:  # pragma: no cover - compiled; its Python twin is the numpy path it is tested against
    k = dir_x.shape[0]
    out = np.full(k, np.inf)
    for b in range(boxes.shape[0]):
        x0, y0, x1, y1 = boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3]
        # a box farther than the reach cannot hold a hit within max_t: skip it (numpy's culling)
        if math.hypot(max(max(x0 - ox, ox - x1), 0.0), max(max(y0 - oy, oy - y1), 0.0)) > reach_m:
            continue
        rx0, ry0 = (x0 - tol_m) - ox, (y0 - tol_m) - oy
        rx1, ry1 = (x1 + tol_m) - ox, (y1 + tol_m) - oy
        for i in range(k):
            # 1/±0 = ±inf (numpy's error model); 0·inf = nan happens only for a ray parallel to a side
            # from exactly on its line: that side bounds nothing, as in `_slab_ray`
            inv_x, inv_y = 1.0 / dir_x[i], 1.0 / dir_y[i]
            x_lo, x_hi, y_lo, y_hi = rx0 * inv_x, rx1 * inv_x, ry0 * inv_y, ry1 * inv_y
            if math.isnan(x_lo):
                x_lo = -np.inf
            if math.isnan(x_hi):
                x_hi = np.inf
            if math.isnan(y_lo):
                y_lo = -np.inf
            if math.isnan(y_hi):
                y_hi = np.inf
            enter = max(max(min(x_lo, x_hi), min(y_lo, y_hi)), 0.0)
            leave = min(min(max(x_lo, x_hi), max(y_lo, y_hi)), max_t)
            if enter <= leave and enter < out[i]:
                out[i] = enter
    for j in range(discs.shape[0]):
        rel_x, rel_y = ox - discs[j, 0], oy - discs[j, 1]
        r = discs[j, 2] + tol_m
        cc = rel_x * rel_x + rel_y * rel_y - r * r
        for i in range(k):
            if cc <= 0.0:
                t = 0.0  # from inside the disc
            else:
                b = dir_x[i] * rel_x + dir_y[i] * rel_y
                disc = b * b - cc
                t = -b - math.sqrt(max(disc, 0.0))
                if not (disc >= 0.0 and t >= 0.0 and t <= max_t):
                    t = np.inf
            if t < out[i]:
                out[i] = t
    return out


def ray_cast_boxes_discs(
    origin: tuple[float, float],
    dir_x: FloatArray,
    dir_y: FloatArray,
    boxes: FloatArray,
    discs: FloatArray,
    max_range_m: float,
    *,
    tol_m: float,
) -> FloatArray:
    """(K,) metres along each unit direction (dir_x, dir_y) (K,) from `origin` to the nearest of the
    closed axis-aligned `boxes` (B, 4) rows [x_lo, y_lo, x_hi, y_hi] and `discs` (C, 3) rows (x, y, r),
    each grown by `tol_m`; 0 from inside one, inf when none lies within `max_range_m`. float64 arrays
    (nothing is converted: a tick passes its own)."""
    ox, oy = float(origin[0]), float(origin[1])
    return _ray_cast(ox, oy, dir_x, dir_y, boxes, discs, tol_m, max_range_m, max_range_m + 2.0 * tol_m)


def numpy_ray_cast_boxes_discs(
    origin: tuple[float, float],
    dir_x: FloatArray,
    dir_y: FloatArray,
    boxes: FloatArray,
    discs: FloatArray,
    max_range_m: float,
    *,
    tol_m: float,
) -> FloatArray:
    """`ray_cast_boxes_discs` in numpy (`ObstacleSet`'s slab and disc tests)."""
    o = np.array([origin[0], origin[1]], dtype=np.float64)
    out = boxes_ray_cast(boxes, o, dir_x, dir_y, max_range_m, tol_m=tol_m)
    if len(discs):
        out = np.minimum(out, discs_ray_cast(discs, o, dir_x, dir_y, max_range_m, tol_m=tol_m))
    return out


# ---- the behaviours' corridors, the tracker's projection, the evidence filter's map test ---------------


@numba.njit(cache=True, nogil=True, inline="always")
def _blocks(d: float, phi: float, heading: float, half_width_m: float, length_m: float) -> bool:
    rel = phi - heading
    along = d * math.cos(rel)
    lateral = d * math.sin(rel)
    return along > 0.0 and along <= length_m and abs(lateral) <= half_width_m


@numba.njit(cache=True, nogil=True)
def in_corridor(
    d_m: FloatArray, phi_rad: FloatArray, heading_rad: float, half_width_m: float, length_m: float
) -> BoolArray:  # pragma: no cover - compiled
    """(P,) which points (distances `d_m`, bearings `phi_rad`, (P,) each) lie in the rectangle of
    `half_width_m` swept `length_m` along `heading_rad` (all relative to the robot)."""
    out = np.empty(d_m.shape[0], dtype=np.bool_)
    for i in range(d_m.shape[0]):
        out[i] = _blocks(d_m[i], phi_rad[i], heading_rad, half_width_m, length_m)
    return out


@numba.njit(cache=True, nogil=True)
def corridors_free(
    d_m: FloatArray, phi_rad: FloatArray, headings_rad: FloatArray, half_width_m: float, length_m: float
) -> BoolArray:  # pragma: no cover - compiled
    """(C,) whether no point lies in the corridor along each of the headings (C,)."""
    out = np.ones(headings_rad.shape[0], dtype=np.bool_)
    for c in range(headings_rad.shape[0]):
        for i in range(d_m.shape[0]):
            if _blocks(d_m[i], phi_rad[i], headings_rad[c], half_width_m, length_m):
                out[c] = False
                break
    return out


@numba.njit(cache=True, nogil=True)
def project_on_segments(
    points: FloatArray, dirs: FloatArray, lens: FloatArray, lo: int, hi: int, x: float, y: float
) -> tuple[int, float, float, float]:  # pragma: no cover - compiled
    """The point (x, y) projected on the segments lo..hi-1 of a polyline (segment k starts at points[k],
    runs along the unit dirs[k] for lens[k]): (k of the nearest, the arc length along it, the squared
    distance, the cross product of its direction with the point's offset from its start). The first
    nearest wins, as numpy's argmin; the arithmetic is `Path.project`'s numpy expression, term by term."""
    best_k, best_t, best_d2, best_cross = lo, 0.0, np.inf, 0.0
    for k in range(lo, hi):
        ax, ay = points[k, 0], points[k, 1]
        dx, dy = dirs[k, 0], dirs[k, 1]
        rx, ry = x - ax, y - ay
        t = min(max(rx * dx + ry * dy, 0.0), lens[k])
        ox, oy = x - (ax + dx * t), y - (ay + dy * t)
        d2 = ox * ox + oy * oy
        if d2 < best_d2 or k == lo:
            best_k, best_t, best_d2, best_cross = k, t, d2, dx * ry - dy * rx
    return best_k, best_t, best_d2, best_cross


@numba.njit(cache=True, nogil=True)
def on_blocked_cells(
    points: FloatArray,
    directions: FloatArray,
    along_m: FloatArray,
    ring: FloatArray,
    blocked: BoolArray,
    origin_x_m: float,
    origin_y_m: float,
    resolution_m: float,
) -> BoolArray:  # pragma: no cover - compiled
    """(P,) whether any probe of each point (P, 2) falls in a blocked cell of `blocked` (H, W) or
    outside it: the point moved `along_m` (A,) along its unit direction (P, 2), or by each offset of
    `ring` (R, 2). Cells as `OccupancyGrid.world_to_cell`: floor((x - origin) / resolution)."""
    height, width = blocked.shape
    out = np.zeros(points.shape[0], dtype=np.bool_)
    n_along = along_m.shape[0]
    for p in range(points.shape[0]):
        for j in range(n_along + ring.shape[0]):
            if j < n_along:
                x = points[p, 0] + along_m[j] * directions[p, 0]
                y = points[p, 1] + along_m[j] * directions[p, 1]
            else:
                x = points[p, 0] + ring[j - n_along, 0]
                y = points[p, 1] + ring[j - n_along, 1]
            col = math.floor((x - origin_x_m) / resolution_m)
            row = math.floor((y - origin_y_m) / resolution_m)
            if col < 0 or col >= width or row < 0 or row >= height or blocked[row, col]:
                out[p] = True
                break
    return out


def numpy_in_corridor(
    d_m: FloatArray, phi_rad: FloatArray, heading_rad: float, half_width_m: float, length_m: float
) -> BoolArray:
    """`in_corridor` in numpy."""
    rel = phi_rad - heading_rad
    along = d_m * np.cos(rel)
    lateral = d_m * np.sin(rel)
    return np.asarray((along > 0.0) & (along <= length_m) & (np.abs(lateral) <= half_width_m), dtype=np.bool_)


def numpy_corridors_free(
    d_m: FloatArray, phi_rad: FloatArray, headings_rad: FloatArray, half_width_m: float, length_m: float
) -> BoolArray:
    """`corridors_free` in numpy: every point against every heading, (C, P) at once."""
    blocked = numpy_in_corridor(d_m[None, :], phi_rad[None, :], headings_rad[:, None], half_width_m, length_m)  # type: ignore[arg-type]
    return np.asarray(~blocked.any(axis=1), dtype=np.bool_)


def numpy_project_on_segments(
    points: FloatArray, dirs: FloatArray, lens: FloatArray, lo: int, hi: int, x: float, y: float
) -> tuple[int, float, float, float]:
    """`project_on_segments` in numpy."""
    a, d, ln = points[lo:hi], dirs[lo:hi], lens[lo:hi]
    xy = np.array([x, y])
    rel = xy - a
    t = np.minimum(np.maximum(np.einsum("ij,ij->i", rel, d), 0.0), ln)  # clamped to the segment
    off = xy - (a + d * t[:, None])
    dist2 = off[:, 0] ** 2 + off[:, 1] ** 2
    k = int(np.argmin(dist2))
    cross = float(d[k, 0] * rel[k, 1] - d[k, 1] * rel[k, 0])
    return lo + k, float(t[k]), float(dist2[k]), cross


def numpy_on_blocked_cells(
    points: FloatArray,
    directions: FloatArray,
    along_m: FloatArray,
    ring: FloatArray,
    blocked: BoolArray,
    origin_x_m: float,
    origin_y_m: float,
    resolution_m: float,
) -> BoolArray:
    """`on_blocked_cells` in numpy: every probe of every point looked up in one pass."""
    if not len(points):
        return np.zeros(0, dtype=bool)
    probes = np.concatenate(
        [
            points[None, :, :] + along_m[:, None, None] * directions[None, :, :],
            points[None, :, :] + ring[:, None, :],
        ]
    ).reshape(-1, 2)
    cells = np.stack(
        [
            np.floor((probes[:, 0] - origin_x_m) / resolution_m),
            np.floor((probes[:, 1] - origin_y_m) / resolution_m),
        ],
        axis=1,
    ).astype(np.int64)
    height, width = blocked.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < width) & (cells[:, 1] >= 0) & (cells[:, 1] < height)
    hit = np.ones(len(cells), dtype=bool)  # outside the map is solid
    hit[inside] = blocked[cells[inside, 1], cells[inside, 0]]
    return np.asarray(hit.reshape(-1, len(points)).any(axis=0), dtype=np.bool_)


KERNELS = ("ray_cast_boxes_discs", "in_corridor", "corridors_free", "project_on_segments", "on_blocked_cells")
_COMPILED = {name: globals()[name] for name in KERNELS}


@contextlib.contextmanager
def numpy_twins() -> Iterator[None]:
    """Within the block, every caller of this module's kernels gets the numpy twins (a benchmark's peer,
    a test's reference); the compiled kernels come back on exit."""
    module = sys.modules[__name__]
    for name in KERNELS:
        setattr(module, name, globals()["numpy_" + name])
    try:
        yield
    finally:
        for name, fn in _COMPILED.items():
            setattr(module, name, fn)


def warm_up() -> None:
    """Compile (or load from the cache) every kernel, so that a control loop's first tick is on time."""
    one = np.ones(1)
    ray_cast_boxes_discs((0.0, 0.0), one, one, np.zeros((1, 4)), np.zeros((1, 3)), 1.0, tol_m=1e-9)
    in_corridor(one, one, 0.0, 0.3, 1.0)
    corridors_free(one, one, one, 0.3, 1.0)
    project_on_segments(np.zeros((2, 2)), np.ones((1, 2)), one, 0, 1, 0.5, 0.5)
    on_blocked_cells(
        np.zeros((1, 2)), np.ones((1, 2)), one, np.zeros((1, 2)), np.zeros((1, 1), bool), 0.0, 0.0, 1.0
    )


__all__ = [
    "KERNELS",
    "corridors_free",
    "in_corridor",
    "numpy_twins",
    "on_blocked_cells",
    "project_on_segments",
    "ray_cast_boxes_discs",
    "warm_up",
]
