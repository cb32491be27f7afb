"""The exact collision validators every returned path must pass (`PlanningWorld` calls them).

Radius 0 on a grid follows the grid geometry of docs/design.md: cell (col, row) is the
closed square [col, col+1] × [row, row+1] in cell units (metres = origin + cells · resolution), outside
the grid is blocked, and a path may touch obstacle boundaries and slide along an edge between a free and a
blocked cell, but may not enter a blocked cell's interior, run along an edge shared by two blocked cells,
or pass through a lattice point where two blocked cells touch only diagonally (a "pinch").
Coordinates within `SNAP_CELLS` of a grid line count as on it, so corners computed in metres stay corners.

Radius r > 0 uses distances: a point or segment is clear when its distance to every rectangle / obstacle
is >= r, up to `TOL_M` (touching allowed). Clearance 0 there means "not through the interior".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from edge_server.planning.rect_validate import (
    TOL_M,
    point_segment_distance,
    points_clear_of_rects,
    segments_clear_of_rects,
)
from shared.geometry import Circle, ConvexPolygon, Obstacle

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

SNAP_CELLS = 1e-9
"""A coordinate within this many cells of an integer lies on that grid line."""

_CHUNK_ELEMS = 1 << 19  # grid-line crossings processed per chunk: bounds the (S, K) temporaries

__all__ = [
    "SNAP_CELLS",
    "TOL_M",
    "GridValidator",
    "grid_points_free",
    "grid_segments_free",
    "points_clear_of_obstacles",
    "points_clear_of_rects",
    "segments_clear_of_obstacles",
    "segments_clear_of_rects",
]


def _snap(u: FloatArray) -> FloatArray:
    r = np.rint(u)
    with np.errstate(invalid="ignore"):  # inf - inf for non-finite input: left as it is
        near = np.abs(u - r) <= SNAP_CELLS
    return np.where(near, r, u)


class GridValidator:
    """The radius-0 grid rule for one (H, W) `blocked` grid, lookup tables built once (reuse it for many
    queries). Points and segments are metres in the map frame; cell (c, r) sits at origin + (c, r)·res."""

    def __init__(self, blocked: npt.ArrayLike, resolution_m: float, origin: npt.ArrayLike) -> None:
        b = np.asarray(blocked, dtype=bool)
        if b.ndim != 2:
            raise ValueError(f"blocked must be 2-D, got shape {b.shape}")
        self.height, self.width = b.shape
        self.resolution_m = float(resolution_m)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(2)
        bp = np.pad(b, 1, constant_values=True)  # cell (c, r) -> bp[r + 1, c + 1]; outside is blocked
        self._bp = bp
        # lattice point (k, m) touches cells (k-1, m-1), (k, m-1), (k-1, m), (k, m) -> lattice_bad[m, k]
        q00, q10, q01, q11 = bp[:-1, :-1], bp[:-1, 1:], bp[1:, :-1], bp[1:, 1:]
        pinch = (q00 & q11 & ~q10 & ~q01) | (q10 & q01 & ~q00 & ~q11)
        self.lattice_bad: BoolArray = (q00 & q10 & q01 & q11) | pinch  # (H+1, W+1)

    # ---- cell units ------------------------------------------------------------------------------
    def to_cells(self, points: npt.ArrayLike) -> FloatArray:
        """(N, 2) metres -> (N, 2) cell units, snapped onto grid lines within `SNAP_CELLS`."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return _snap((p - self.origin) / self.resolution_m)

    def _cell(self, cx: IntArray, cy: IntArray) -> BoolArray:
        """Blocked flags of cells (cx, cy) (any shape) for cells in [-1, W] × [-1, H] (outside is
        blocked); callers keep indices in that range, so no clipping is needed."""
        return np.asarray(self._bp[cy + 1, cx + 1], dtype=np.bool_)

    def _after(
        self, px: FloatArray, py: FloatArray, sx: IntArray, sy: IntArray, on_v: BoolArray, on_h: BoolArray
    ) -> BoolArray:
        """Whether the cell a segment enters just after the point (px, py) (cell units, snapped, inside
        the grid) moving in direction signs (sx, sy) is blocked. On a grid line (on_v: x = px constant,
        on_h: y constant) it fails only if the cells on both sides are blocked."""
        fx, fy = np.floor(px), np.floor(py)
        cx = (fx - ((fx == px) & (sx < 0))).astype(np.int64)
        cy = (fy - ((fy == py) & (sy < 0))).astype(np.int64)
        out = self._cell(cx, cy)
        if on_v.any():  # on_v rows have cx = px >= 0, so cx - 1 >= -1 there
            out &= ~on_v | self._cell(np.maximum(cx - 1, -1), cy)
        if on_h.any():
            out &= ~on_h | self._cell(cx, np.maximum(cy - 1, -1))
        return out

    # ---- points ----------------------------------------------------------------------------------
    def cells_free(self, u: FloatArray) -> BoolArray:
        """(N,) the radius-0 point rule for snapped cell-unit points u (N, 2)."""
        ok = np.all(np.isfinite(u), axis=1) & (u[:, 0] >= 0) & (u[:, 0] <= self.width)
        ok &= (u[:, 1] >= 0) & (u[:, 1] <= self.height)
        out = np.zeros(len(u), dtype=bool)
        if not ok.any():
            return out
        v = u[ok]
        fx, fy = np.floor(v[:, 0]), np.floor(v[:, 1])
        ix, iy = fx == v[:, 0], fy == v[:, 1]
        cx, cy = fx.astype(np.int64), fy.astype(np.int64)
        blocked = self._cell(cx, cy)
        blocked &= ~ix | self._cell(cx - 1, cy)  # on a vertical edge: both sides blocked (cx - 1 >= -1)
        blocked &= ~iy | self._cell(cx, cy - 1)
        corner = ix & iy  # a lattice point: interior of 4 blocked cells, or a pinch
        if corner.any():
            blocked[corner] = self.lattice_bad[cy[corner], cx[corner]]
        out[ok] = ~blocked
        return out

    def points_free(self, points: npt.ArrayLike) -> BoolArray:
        """(N,) each point (N, 2) metres is free under the radius-0 rule."""
        return self.cells_free(self.to_cells(points))

    # ---- segments --------------------------------------------------------------------------------
    def segments_free(
        self, starts: npt.ArrayLike, ends: npt.ArrayLike, *, endpoints_free: bool = False
    ) -> BoolArray:
        """(S,) each segment starts[i]-ends[i] ((S, 2) metres) is free under the radius-0 rule.
        `endpoints_free`: the caller knows every endpoint is a free point inside the grid (skips its test).

        Every stretch of a segment between two consecutive grid-line crossings lies in one cell (or on one
        grid line): the cell entered after the start and after each crossing must be free (on a line: not
        both sides blocked), and each lattice point crossed must not be a pinch (or inside 4 blocked
        cells). The crossings are never sorted: each one names the cell that follows it.
        """
        a, b = self.to_cells(starts), self.to_cells(ends)
        if a.shape != b.shape:
            raise ValueError(f"starts {a.shape} and ends {b.shape} differ in shape")
        ok = np.ones(len(a), dtype=bool) if endpoints_free else self.cells_free(a) & self.cells_free(b)
        d = b - a
        todo = np.flatnonzero(ok & np.any(d != 0, axis=1))
        if len(todo) == 0:
            return ok
        a, b, d = a[todo], b[todo], d[todo]
        s = np.sign(d).astype(np.int64)
        on_v = (d[:, 0] == 0) & (np.floor(a[:, 0]) == a[:, 0])
        on_h = (d[:, 1] == 0) & (np.floor(a[:, 1]) == a[:, 1])
        bad = self._after(a[:, 0], a[:, 1], s[:, 0], s[:, 1], on_v, on_h)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        n = np.maximum(np.ceil(hi) - np.floor(lo) - 1, 0).astype(np.int64)  # (S, 2) lines crossed strictly
        first = np.where(s > 0, np.floor(a) + 1, np.ceil(a) - 1)  # first line crossed, per axis
        total = n.sum(axis=1)
        if int(total.max()) * len(total) <= _CHUNK_ELEMS:  # one chunk: no need to sort
            bad |= self._crossings_bad(a, d, s, n, first, on_v, on_h)
            ok[todo] = ~bad
            return ok
        order = np.argsort(total, kind="stable")
        p = 0
        while p < len(order):
            if total[order[p]] == 0:  # no crossings: the start's cell is the whole segment
                p = int(np.searchsorted(total[order], 0, side="right"))
                continue
            width = np.maximum(total[order[p:]], 1)
            q = p + max(1, int(np.searchsorted(np.arange(1, len(width) + 1) * width, _CHUNK_ELEMS, "right")))
            idx = order[p:q]
            bad[idx] |= self._crossings_bad(a[idx], d[idx], s[idx], n[idx], first[idx], on_v[idx], on_h[idx])
            p = q
        ok[todo] = ~bad
        return ok

    def _crossings_bad(
        self,
        a: FloatArray,
        d: FloatArray,
        s: IntArray,
        n: IntArray,
        first: FloatArray,
        on_v: BoolArray,
        on_h: BoolArray,
    ) -> BoolArray:
        """(S,) whether any crossing of a vertical or horizontal grid line by the segments a + t·d leads
        into a blocked cell or passes a bad lattice point. Crossings of both kinds share one (S, K) array."""
        j = [np.arange(int(n[:, ax].max())) for ax in (0, 1)]
        valid = np.concatenate([j[0] < n[:, :1], j[1] < n[:, 1:]], axis=1)
        lx = first[:, :1] + j[0] * s[:, :1]  # the crossed lines: exact integers
        ly = first[:, 1:] + j[1] * s[:, 1:]
        # rows that do not move along an axis have no crossings of its lines (their slots are padding)
        sxy = np.divide(d[:, 0], d[:, 1], out=np.zeros(len(d)), where=d[:, 1] != 0)[:, None]
        syx = np.divide(d[:, 1], d[:, 0], out=np.zeros(len(d)), where=d[:, 0] != 0)[:, None]
        px = np.concatenate([lx, _snap(a[:, :1] + (ly - a[:, 1:]) * sxy)], axis=1)
        py = np.concatenate([_snap(a[:, 1:] + (lx - a[:, :1]) * syx), ly], axis=1)
        px = np.where(valid, px, 0.5)  # padding: a harmless point inside the grid
        py = np.where(valid, py, 0.5)
        bad = self._after(px, py, s[:, :1], s[:, 1:], on_v[:, None], on_h[:, None]) & valid
        corner = valid & (np.floor(px) == px) & (np.floor(py) == py)
        if corner.any():
            bad[corner] |= self.lattice_bad[py[corner].astype(np.int64), px[corner].astype(np.int64)]
        return np.asarray(bad.any(axis=1), dtype=np.bool_)


_VALIDATORS: dict[tuple[bytes, tuple[int, ...], float, float, float], GridValidator] = {}
_VALIDATORS_KEPT = 4


def _validator(blocked: npt.ArrayLike, resolution_m: float, origin: npt.ArrayLike) -> GridValidator:
    """A `GridValidator`, reused while the same grid comes back (`PlanningWorld` validates every path of
    a map against one array); keyed by the grid's bytes, so an edited array never meets a stale table."""
    b = np.ascontiguousarray(blocked, dtype=bool)
    o = np.asarray(origin, dtype=np.float64).reshape(2)
    key = (b.tobytes(), b.shape, float(resolution_m), float(o[0]), float(o[1]))
    v = _VALIDATORS.get(key)
    if v is None:
        if len(_VALIDATORS) >= _VALIDATORS_KEPT:
            _VALIDATORS.pop(next(iter(_VALIDATORS)))
        v = _VALIDATORS[key] = GridValidator(b, resolution_m, o)
    return v


def grid_points_free(
    blocked: npt.ArrayLike, points: npt.ArrayLike, resolution_m: float, origin: npt.ArrayLike
) -> BoolArray:
    """(N,) bool: each point (N, 2) metres is free under the radius-0 rule (module docstring): not inside
    a blocked cell, on an edge between two blocked cells, at a corner of 4 blocked cells, at a pinch, or
    outside the grid (on the outer border it is free when the adjacent inside cell is)."""
    return _validator(blocked, resolution_m, origin).points_free(points)


def grid_segments_free(
    blocked: npt.ArrayLike,
    starts: npt.ArrayLike,
    ends: npt.ArrayLike,
    resolution_m: float,
    origin: npt.ArrayLike,
) -> BoolArray:
    """(S,) bool: each segment starts[i]-ends[i] ((S, 2) metres) is free under the radius-0 rule: it may
    touch blocked cells and slide along free/blocked edges, but not cross a blocked interior, run along an
    edge of two blocked cells, pass a pinch, or leave the grid. A `GridValidator` skips the table lookup."""
    return _validator(blocked, resolution_m, origin).segments_free(starts, ends)


# ---- circles and convex polygons -----------------------------------------------------------------
def _boxes_near(
    lo: FloatArray, hi: FloatArray, bounds: tuple[float, float, float, float], margin: float
) -> IntArray:
    x0, y0, x1, y1 = bounds
    near = (hi[:, 0] >= x0 - margin) & (lo[:, 0] <= x1 + margin)
    near &= (hi[:, 1] >= y0 - margin) & (lo[:, 1] <= y1 + margin)
    return np.flatnonzero(near)


def points_clear_of_obstacles(
    obstacles: Sequence[Obstacle], points: npt.ArrayLike, clearance_m: float
) -> BoolArray:
    """(N,) bool: each point (N, 2) metres lies at least `clearance_m` from every obstacle (touching
    allowed, up to `TOL_M`; with clearance 0: not strictly inside). Bounding boxes cull far pairs."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ok: BoolArray = np.all(np.isfinite(p), axis=1)
    for ob in obstacles:
        idx = _boxes_near(p, p, ob.bounds(), clearance_m + TOL_M)
        idx = idx[ok[idx]]
        if len(idx):
            ok[idx] = ob.signed_distance(p[idx]) >= clearance_m - TOL_M
    return ok


def segments_clear_of_obstacles(
    obstacles: Sequence[Obstacle], starts: npt.ArrayLike, ends: npt.ArrayLike, clearance_m: float
) -> BoolArray:
    """(S,) bool: each segment starts[i]-ends[i] ((S, 2) metres) keeps `clearance_m` from every obstacle:
    exact segment-circle and segment-convex-polygon distances (0 when the segment crosses the interior).
    With clearance 0, touching or sliding along a boundary is allowed, crossing the interior is not."""
    a = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
    if a.shape != b.shape:
        raise ValueError(f"starts {a.shape} and ends {b.shape} differ in shape")
    ok: BoolArray = np.all(np.isfinite(a) & np.isfinite(b), axis=1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    for ob in obstacles:
        idx = _boxes_near(lo, hi, ob.bounds(), clearance_m + TOL_M)
        idx = idx[ok[idx]]
        if not len(idx):
            continue
        sa, sb = a[idx], b[idx]
        if isinstance(ob, Circle):
            dist = point_segment_distance(ob.center[None], sa, sb)[0] - ob.radius_m
            ok[idx] = dist >= clearance_m - TOL_M
            continue
        assert isinstance(ob, ConvexPolygon)
        through = ob.segments_intersect(sa, sb, tol_m=TOL_M)
        if clearance_m > 0:
            # Disjoint convex sets: the nearest pair includes a segment endpoint or a polygon vertex.
            dist = np.minimum(ob.signed_distance(sa), ob.signed_distance(sb))
            dist = np.minimum(dist, point_segment_distance(ob.vertices, sa, sb).min(axis=0))
            ok[idx] = ~through & (dist >= clearance_m - TOL_M)
        else:
            ok[idx] = ~through
    return ok
