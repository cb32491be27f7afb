"""Exact clearance tests of points and segments against many axis-aligned rectangles (the blocked cells
of a grid, merged), with a uniform bucket grid that culls far pairs so thousands of rectangles and
queries stay cheap. Used for robots of radius r > 0 (`PlanningWorld.points_free` / `segments_free`).

Rectangles are (R, 4) rows [x0, y0, x1, y1] in metres (x0 < x1, y0 < y1). Distances are Euclidean;
touching is allowed up to `TOL_M`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from shared.geometry import TOL_M

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

_MAX_BUCKETS_PER_AXIS = 2048
_PIECES_PER_CHUNK = 1 << 17  # segment pieces tested together: bounds the pair temporaries

__all__ = ["TOL_M", "point_segment_distance", "points_clear_of_rects", "segments_clear_of_rects"]


def point_segment_distance(points: FloatArray, starts: FloatArray, ends: FloatArray) -> FloatArray:
    """(N, S) metres from every point (N, 2) to every segment starts[j]-ends[j] ((S, 2) each)."""
    d = ends - starts
    dd = np.einsum("ij,ij->i", d, d)
    rel = points[:, None, :] - starts[None, :, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dd > 0, np.einsum("nsj,sj->ns", rel, d) / dd, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.asarray(np.linalg.norm(rel - t[..., None] * d[None], axis=2), dtype=np.float64)


def _expand(counts: IntArray) -> tuple[IntArray, IntArray]:
    """For counts (Q,): (owner, offset) arrays of length Σ counts enumerating 0..counts[q]-1 per q."""
    owner = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    return owner, np.arange(len(owner)) - starts[owner]


class _RectIndex:
    """Rectangles grown by `margin`, registered in every bucket of a uniform grid they overlap."""

    def __init__(self, rects: FloatArray, margin: float) -> None:
        lo, hi = rects[:, :2] - margin, rects[:, 2:] + margin
        self.lo0 = lo.min(axis=0)
        self.hi0 = hi.max(axis=0)
        ext = np.maximum(self.hi0 - self.lo0, 1e-12)
        # About one rectangle per bucket, and never more than _MAX_BUCKETS_PER_AXIS buckets on a side.
        size = max(math.sqrt(float(ext[0] * ext[1]) / len(rects)), float(ext.max()) / _MAX_BUCKETS_PER_AXIS)
        self.size = size
        self.nb = np.maximum(np.ceil(ext / size).astype(np.int64), 1)
        b0, b1 = self._bucket(lo), self._bucket(hi)
        w = b1 - b0 + 1
        owner, off = _expand(w[:, 0] * w[:, 1])
        bucket = (b0[owner, 1] + off // w[owner, 0]) * self.nb[0] + b0[owner, 0] + off % w[owner, 0]
        order = np.argsort(bucket, kind="stable")
        self.rect_of = owner[order]
        counts = np.bincount(bucket, minlength=int(self.nb[0] * self.nb[1]))
        self.count = counts
        self.start = np.cumsum(counts) - counts

    def _bucket(self, xy: FloatArray) -> IntArray:
        b = np.floor((xy - self.lo0) / self.size).astype(np.int64)
        return np.asarray(np.minimum(np.maximum(b, 0), self.nb - 1), dtype=np.int64)

    def pairs(self, lo: FloatArray, hi: FloatArray) -> tuple[IntArray, IntArray]:
        """(query, rect) index pairs whose buckets meet, for query boxes lo, hi (Q, 2); may repeat a pair."""
        inside = np.all((hi >= self.lo0) & (lo <= self.hi0), axis=1)
        b0, b1 = self._bucket(lo), self._bucket(hi)
        w = b1 - b0 + 1
        cnt = np.where(inside, w[:, 0] * w[:, 1], 0)
        q, off = _expand(cnt)
        bucket = (b0[q, 1] + off // w[q, 0]) * self.nb[0] + b0[q, 0] + off % w[q, 0]
        own, k = _expand(self.count[bucket])
        return q[own], self.rect_of[self.start[bucket[own]] + k]


_INDEX_CACHE: dict[tuple[bytes, float], _RectIndex] = {}
_INDEX_CACHE_SIZE = 8


def _index(rects: FloatArray, margin: float) -> _RectIndex:
    """The bucket index of these rectangles, reused while the same values come back (planners query the
    same map many times); keyed by the rectangles' bytes, so an edited array never hits a stale entry."""
    key = (rects.tobytes(), margin)
    index = _INDEX_CACHE.get(key)
    if index is None:
        if len(_INDEX_CACHE) >= _INDEX_CACHE_SIZE:
            _INDEX_CACHE.pop(next(iter(_INDEX_CACHE)))
        index = _INDEX_CACHE[key] = _RectIndex(rects, margin)
    return index


def _point_rect_signed(p: FloatArray, r: FloatArray) -> FloatArray:
    """(P,) signed distance (negative inside) from points p (P, 2) to rectangles r (P, 4), pairwise."""
    dx = np.maximum(r[:, 0] - p[:, 0], p[:, 0] - r[:, 2])
    dy = np.maximum(r[:, 1] - p[:, 1], p[:, 1] - r[:, 3])
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    return np.where((dx <= 0) & (dy <= 0), np.maximum(dx, dy), outside)


def _crosses_interior(a: FloatArray, d: FloatArray, r: FloatArray) -> BoolArray:
    """(P,) whether segments a + t·d (t in [0, 1]) meet the open rectangles r shrunk by `TOL_M`, pairwise
    (Liang-Barsky clipping)."""
    enter, leave = np.zeros(len(a)), np.ones(len(a))
    ok = np.ones(len(a), dtype=bool)
    for ax in (0, 1):
        lo, hi = r[:, ax] + TOL_M, r[:, ax + 2] - TOL_M
        moving = d[:, ax] != 0
        ok &= moving | ((a[:, ax] > lo) & (a[:, ax] < hi))
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - a[:, ax]) / d[:, ax], (hi - a[:, ax]) / d[:, ax]
        enter = np.where(moving, np.maximum(enter, np.minimum(t1, t2)), enter)
        leave = np.where(moving, np.minimum(leave, np.maximum(t1, t2)), leave)
    return ok & (enter < leave)


def _segment_rect_distance(a: FloatArray, b: FloatArray, r: FloatArray) -> FloatArray:
    """(P,) distance between segments a-b and rectangles r that do not cross each other, pairwise: for
    disjoint convex sets the nearest pair holds a segment endpoint or a rectangle corner."""
    dist = np.minimum(_point_rect_signed(a, r), _point_rect_signed(b, r))
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    for cx, cy in ((0, 1), (2, 1), (2, 3), (0, 3)):
        c = np.stack([r[:, cx], r[:, cy]], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(dd > 0, np.einsum("ij,ij->i", c - a, d) / dd, 0.0)
        t = np.clip(t, 0.0, 1.0)
        dist = np.minimum(dist, np.linalg.norm(a + t[:, None] * d - c, axis=1))
    return dist


def _as_rects(rects: npt.ArrayLike) -> FloatArray:
    return np.ascontiguousarray(np.asarray(rects, dtype=np.float64).reshape(-1, 4))


def points_clear_of_rects(rects: npt.ArrayLike, points: npt.ArrayLike, clearance_m: float) -> BoolArray:
    """(N,) bool: each point (N, 2) metres lies at least `clearance_m` from every rectangle (R, 4)
    [x0, y0, x1, y1] (touching allowed, up to `TOL_M`; with clearance 0: not strictly inside)."""
    r = _as_rects(rects)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ok: BoolArray = np.all(np.isfinite(p), axis=1)
    idx = np.flatnonzero(ok)
    if len(r) == 0 or len(idx) == 0:
        return ok
    index = _index(r, max(clearance_m, 0.0) + 2 * TOL_M)
    qi, ri = index.pairs(p[idx], p[idx])
    bad = _point_rect_signed(p[idx[qi]], r[ri]) < clearance_m - TOL_M
    ok[idx[qi[bad]]] = False
    return ok


def segments_clear_of_rects(
    rects: npt.ArrayLike, starts: npt.ArrayLike, ends: npt.ArrayLike, clearance_m: float
) -> BoolArray:
    """(S,) bool: each segment starts[i]-ends[i] ((S, 2) metres) keeps `clearance_m` from every rectangle
    (R, 4): the exact segment-rectangle distance (0 when the segment crosses the rectangle) must be
    >= clearance_m - `TOL_M`; with clearance 0 only crossing the interior fails.

    Segments are cut into pieces no longer than a bucket so each piece meets at most 2 × 2 buckets.
    """
    r = _as_rects(rects)
    a = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
    if a.shape != b.shape:
        raise ValueError(f"starts {a.shape} and ends {b.shape} differ in shape")
    ok: BoolArray = np.all(np.isfinite(a) & np.isfinite(b), axis=1)
    idx = np.flatnonzero(ok)
    if len(r) == 0 or len(idx) == 0:
        return ok
    index = _index(r, max(clearance_m, 0.0) + 2 * TOL_M)
    n_pieces = np.maximum(np.ceil(np.linalg.norm(b[idx] - a[idx], axis=1) / index.size), 1).astype(np.int64)
    csum = np.cumsum(n_pieces)
    c0 = 0
    while c0 < len(idx):
        base = csum[c0 - 1] if c0 else 0
        c1 = max(c0 + 1, int(np.searchsorted(csum, base + _PIECES_PER_CHUNK, side="right")))
        seg = idx[c0:c1]
        owner, j = _expand(n_pieces[c0:c1])
        n = n_pieces[c0:c1][owner][:, None]
        d = b[seg[owner]] - a[seg[owner]]
        pa = a[seg[owner]] + d * (j[:, None] / n)
        pb = a[seg[owner]] + d * ((j[:, None] + 1) / n)
        qi, ri = index.pairs(np.minimum(pa, pb), np.maximum(pa, pb))
        sa, sb, rr = pa[qi], pb[qi], r[ri]
        bad = _crosses_interior(sa, sb - sa, rr)
        if clearance_m > 0:
            rest = ~bad
            bad[rest] = _segment_rect_distance(sa[rest], sb[rest], rr[rest]) < clearance_m - TOL_M
        ok[seg[owner[qi[bad]]]] = False
        c0 = c1
    return ok
