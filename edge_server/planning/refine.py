"""Refinement of a nearly valid path: the penalty acts on points, so a segment between two free points
can still clip an obstacle's corner. `refine_path` wraps each such segment round the obstacle it hits,
along the obstacle's (slightly inflated) convex hull on the shorter side, until the path validates.
"""

from __future__ import annotations

import logging

import numpy as np
import numpy.typing as npt

from edge_server.planning.world import PlanningWorld
from shared.geometry import ConvexPolygon

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]

WRAP_MARGIN_CELLS = 1e-3  # how far outside the robot-inflated obstacle the inserted corners lie


def refine_path(world: PlanningWorld, path: npt.ArrayLike, *, max_repairs: int = 200) -> FloatArray | None:
    """A valid version of `path` (P, 2), or None. Start and goal are kept; interior points that are not
    free are dropped; each invalid segment is replaced by a detour round the first obstacle it hits.
    Detours only add points between a segment's own two ends, so every invalid segment of a round is
    repaired at once, and only the new segments are checked again (one exact check per round)."""
    w = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(w) < 2:
        return None
    free = world.points_free(w)
    if not (free[0] and free[-1]):
        return None
    arr = np.concatenate([w[:1], w[1:-1][free[1:-1]], w[-1:]])
    seg_ok = world.segments_free(arr[:-1], arr[1:])
    polys: list[ConvexPolygon] | None = None
    boxes = np.zeros((0, 4))
    repairs = 0
    while not seg_ok.all():
        if polys is None:
            polys = world.convex_obstacles(
                inflate_m=world.robot_radius_m + WRAP_MARGIN_CELLS * world.resolution_m
            )
            boxes = np.array([p.bounds() for p in polys]).reshape(-1, 4)
        pts = [arr[0]]
        known: list[bool] = []  # segment k of the new path: an old segment already found free
        for i in np.arange(len(arr) - 1):
            if not seg_ok[i]:
                if repairs >= max_repairs:
                    log.debug("refine_path gave up after %d repairs", max_repairs)
                    return None
                detour = _detour(arr[i], arr[i + 1], polys, boxes)
                if detour is None:
                    return None
                repairs += 1
                pts += detour
                known += [False] * len(detour)
            pts.append(arr[i + 1])
            known.append(bool(seg_ok[i]))
        arr = np.array(pts)
        seg_ok = np.array(known)
        todo = np.flatnonzero(~seg_ok)
        seg_ok[todo] = world.segments_free(arr[todo], arr[todo + 1])
    return drop_duplicates(arr)


def _detour(
    a: FloatArray, b: FloatArray, polys: list[ConvexPolygon], boxes: FloatArray | None = None
) -> list[FloatArray] | None:
    """Corners to insert between a and b to go round the first polygon the segment a-b enters.
    boxes: (len(polys), 4) the polygons' bounds [x0, y0, x1, y1], where the caller has them."""
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    first: tuple[float, ConvexPolygon] | None = None
    d = b - a
    if boxes is None:
        boxes = np.array([p.bounds() for p in polys]).reshape(-1, 4)
    # the polygons whose bounding box meets the segment's, in their order
    near = (boxes[:, 2] >= lo[0]) & (boxes[:, 0] <= hi[0]) & (boxes[:, 3] >= lo[1]) & (boxes[:, 1] <= hi[1])
    for i in np.flatnonzero(near):
        poly = polys[i]
        if not poly.intersects_segment(a, b):
            continue
        # entry parameter along a-b (Cyrus-Beck on the half-planes)
        hp = poly.halfplanes()
        num = -(hp[:, :2] @ a + hp[:, 2])
        den = hp[:, :2] @ d
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den < 0, num / den, -np.inf)
        entry = float(np.max(t)) if len(t) else 0.0
        if first is None or entry < first[0]:
            first = (entry, poly)
    if first is None:
        return None  # invalid for another reason (e.g. the map border): cannot wrap
    poly = first[1]
    if poly.contains(np.array([a, b])).any():
        return None
    return _hull_chain(a, b, poly.vertices)


def _hull_chain(a: FloatArray, b: FloatArray, vertices: FloatArray) -> list[FloatArray] | None:
    """The shorter of the two chains from a to b along the convex hull of {a, b} ∪ vertices, without a, b."""
    pts = np.vstack([a, b, vertices])
    hull = _convex_hull(pts)
    if 0 not in hull or 1 not in hull:
        return None
    ia, ib = hull.index(0), hull.index(1)
    k = len(hull)
    fwd = [hull[(ia + j) % k] for j in range(1, (ib - ia) % k)]
    bwd = [hull[(ia - j) % k] for j in range(1, (ia - ib) % k)]

    def length(chain: list[int]) -> float:
        seq = np.vstack([a, pts[chain].reshape(-1, 2), b])
        return float(np.sum(np.linalg.norm(np.diff(seq, axis=0), axis=1)))

    chain = min((fwd, bwd), key=length)
    return [pts[i] for i in chain] if chain else None


def _convex_hull(pts: FloatArray) -> list[int]:
    """Indices of the convex hull of pts (N, 2), counter-clockwise (Andrew's monotone chain)."""
    order = sorted(range(len(pts)), key=lambda i: (pts[i, 0], pts[i, 1]))

    def cross(o: int, p: int, q: int) -> float:
        return float(
            (pts[p, 0] - pts[o, 0]) * (pts[q, 1] - pts[o, 1])
            - (pts[p, 1] - pts[o, 1]) * (pts[q, 0] - pts[o, 0])
        )

    lower: list[int] = []
    for i in order:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], i) <= 1e-12:
            lower.pop()
        lower.append(i)
    upper: list[int] = []
    for i in reversed(order):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], i) <= 1e-12:
            upper.pop()
        upper.append(i)
    return lower[:-1] + upper[:-1]


def drop_duplicates(w: FloatArray) -> FloatArray:
    """`w` (P, 2) without points that repeat the one before (the last point is always kept)."""
    keep = np.ones(len(w), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(w, axis=0), axis=1) > 1e-9
    keep[-1] = True
    return w[keep]
