"""The tables `penalty.ObstacleField` is built from: the obstacles' half-plane rows, the (bucket,
obstacle) pairs of a culling grid, the obstacles' sharpest corner and their rectangle form.

Construction-time geometry in numpy, apart from the torch hot path that reads it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from shared.geometry import ConvexPolygon

_BIG = 1e4  # metres: a half-plane row this far off is exactly satisfied (or violated) by every point


def halfplane_table(polygons: Sequence[ConvexPolygon]) -> tuple[np.ndarray, np.ndarray]:
    """The polygons' half-plane rows, (K + 1, E_max, 3), and their bounding boxes, (max(K, 1), 4).

    Row K is a dummy obstacle that no point is inside (every row 0·x + 0·y + BIG < 0 fails, so Z = 0
    exactly); the buckets pad with it. A polygon's unused rows are 0·x + 0·y − BIG < 0, always true
    (h = 1 exactly). Both have h(1 − h) = 0: no gradient, and no masks in the hot loop."""
    k = len(polygons)
    e_max = max((len(p.vertices) for p in polygons), default=3)
    hp = np.zeros((k + 1, e_max, 3))
    hp[:, :, 2] = -_BIG
    hp[k, :, 2] = _BIG
    boxes = np.zeros((max(k, 1), 4))
    for i, poly in enumerate(polygons):
        rows = poly.halfplanes()
        hp[i, : len(rows)] = rows
        boxes[i] = poly.bounds()
    return hp, boxes


def bucket_pairs(
    boxes: np.ndarray, reach_m: float, bucket_m: float, x0: float, y0: float, nx: int, ny: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (bucket, obstacle) pair of a grid (cells `bucket_m`, origin x0, y0, nx × ny) whose bucket lies
    within `reach_m` of the obstacle's bounding box (`boxes` (K, 4) [x0, y0, x1, y1]), sorted by bucket,
    then by that distance: (bucket, obstacle id, distance), each (P,)."""
    k = len(boxes)
    if k == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    c0 = np.clip(np.floor((boxes[:, 0] - reach_m - x0) / bucket_m), 0, nx - 1).astype(np.int64)
    c1 = np.clip(np.floor((boxes[:, 2] + reach_m - x0) / bucket_m), 0, nx - 1).astype(np.int64)
    r0 = np.clip(np.floor((boxes[:, 1] - reach_m - y0) / bucket_m), 0, ny - 1).astype(np.int64)
    r1 = np.clip(np.floor((boxes[:, 3] + reach_m - y0) / bucket_m), 0, ny - 1).astype(np.int64)
    w, h = c1 - c0 + 1, r1 - r0 + 1
    ids = np.repeat(np.arange(k), w * h)
    local = np.arange(len(ids)) - np.repeat(np.cumsum(w * h) - w * h, w * h)
    col = c0[ids] + local % w[ids]
    row = r0[ids] + local // w[ids]
    # distance between the bucket's square and the obstacle's box
    dx = np.maximum(
        0.0, np.maximum(boxes[ids, 0] - (x0 + (col + 1) * bucket_m), x0 + col * bucket_m - boxes[ids, 2])
    )
    dy = np.maximum(
        0.0, np.maximum(boxes[ids, 1] - (y0 + (row + 1) * bucket_m), y0 + row * bucket_m - boxes[ids, 3])
    )
    dist = np.hypot(dx, dy)
    keep = dist <= reach_m
    bucket = (row * nx + col)[keep]
    ids, dist = ids[keep], dist[keep]
    order = np.lexsort((ids, dist, bucket))
    return bucket[order], ids[order], dist[order]


def corner_cos(polygons: Sequence[ConvexPolygon]) -> float:
    """κ = min over the polygons' corners of cos(θ/2), θ the corner's exterior angle: outside a convex
    polygon at distance d, the edge violated by the most has u ≥ κ·d."""
    kappa = 1.0
    for poly in polygons:
        v = np.asarray(poly.vertices, dtype=np.float64)
        d = np.roll(v, -1, axis=0) - v  # edge directions
        a = d / np.linalg.norm(d, axis=1, keepdims=True)
        b = np.roll(a, -1, axis=0)
        turn = np.arccos(np.clip((a * b).sum(1), -1.0, 1.0))  # exterior angle at each vertex
        kappa = min(kappa, float(np.cos(turn.max() / 2)))
    return max(kappa, 1e-3)


def box_offsets(hp: np.ndarray) -> np.ndarray | None:
    """(K, 4) offsets [c0, c1, c2, c3] of the rows [−1, 0, c0], [1, 0, c1], [0, −1, c2], [0, 1, c3] where
    every obstacle of the half-plane table `hp` (K, E, 3) is an axis-aligned rectangle (four edges, unit
    normals −x, +x, −y, +y in any order, up to rounding); None otherwise."""
    if hp.shape[1] != 4:
        return None
    normals = ((-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0))
    out = np.empty((hp.shape[0], 4))
    for i, rows in enumerate(hp):
        for j, (a, b) in enumerate(normals):
            hit = np.nonzero((np.abs(rows[:, 0] - a) < 1e-9) & (np.abs(rows[:, 1] - b) < 1e-9))[0]
            if len(hit) != 1:
                return None
            out[i, j] = rows[hit[0], 2]
    return out
