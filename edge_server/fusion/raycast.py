"""Exact, vectorised grid traversal of line segments: every cell each segment passes through.

Works in cell units (u = (p - origin) / resolution). A segment from a to b crosses the vertical grid
lines between floor(a_x) and floor(b_x) and likewise the horizontal ones; sorting all crossing
parameters t ∈ [0, 1] per segment splits it into pieces that each lie in one cell, which the midpoint of
the piece names. This is the Amanatides-Woo traversal done for all segments at once with ragged arrays,
so a scan of thousands of beams costs a few numpy calls instead of a Python loop per cell.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


def _ragged_offsets(counts: IntArray) -> tuple[IntArray, IntArray]:
    """For per-segment counts (N,): (segment index, index within the segment), each (sum(counts),)."""
    total = int(counts.sum())
    seg = np.repeat(np.arange(len(counts), dtype=np.int64), counts)
    starts = np.cumsum(counts) - counts
    within = np.arange(total, dtype=np.int64) - np.repeat(starts, counts)
    return seg, within


def _crossings(a: FloatArray, b: FloatArray) -> tuple[IntArray, FloatArray]:
    """Parameters t at which segments a→b (each (N,), cell units, one axis) cross integer grid lines.

    Returns (segment index, t), each (K,) with K = Σ |floor(b) - floor(a)|.
    """
    ca, cb = np.floor(a).astype(np.int64), np.floor(b).astype(np.int64)
    counts = np.abs(cb - ca)
    seg, within = _ragged_offsets(counts)
    lo = np.minimum(ca, cb)[seg]
    line = (lo + 1 + within).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (line - a[seg]) / (b - a)[seg]  # counts > 0 implies b != a on this axis
    return seg, np.clip(t, 0.0, 1.0)


def segment_cells(
    starts_m: npt.ArrayLike,
    ends_m: npt.ArrayLike,
    *,
    resolution_m: float,
    origin_m: tuple[float, float] = (0.0, 0.0),
) -> tuple[IntArray, IntArray, IntArray]:
    """The cells every segment starts[i]→ends[i] passes through, both end cells included.

    starts_m, ends_m: (N, 2) metres in the map frame. Returns (segment, col, row), each (K,) int64:
    segment i passes through cell (col, row), in order along the segment; a cell may repeat where the
    segment passes exactly through a grid corner. Cells may lie outside any grid: the caller filters.
    """
    s = np.asarray(starts_m, dtype=np.float64).reshape(-1, 2)
    e = np.asarray(ends_m, dtype=np.float64).reshape(-1, 2)
    if s.shape != e.shape:
        raise ValueError(f"starts {s.shape} and ends {e.shape} differ in shape")
    if not resolution_m > 0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    n = len(s)
    if n == 0:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty, empty
    o = np.asarray(origin_m, dtype=np.float64)
    a = (s - o) / resolution_m
    b = (e - o) / resolution_m
    seg_x, t_x = _crossings(a[:, 0], b[:, 0])
    seg_y, t_y = _crossings(a[:, 1], b[:, 1])
    ids = np.arange(n, dtype=np.int64)
    seg = np.concatenate([ids, ids, seg_x, seg_y])
    t = np.concatenate([np.zeros(n), np.ones(n), t_x, t_y])
    order = np.lexsort((t, seg))
    seg, t = seg[order], t[order]
    same = seg[1:] == seg[:-1]  # consecutive parameters of one segment bound one piece
    piece_seg = seg[1:][same]
    mid = 0.5 * (t[1:][same] + t[:-1][same])
    pts = a[piece_seg] + mid[:, None] * (b - a)[piece_seg]
    cells = np.floor(pts).astype(np.int64)
    # the end pieces name the end cells exactly: a crossing rounded to just before t = 1 (an end on a
    # grid line) would otherwise leave a sliver piece in the cell before it
    first = np.flatnonzero(np.r_[True, piece_seg[1:] != piece_seg[:-1]])
    last = np.r_[first[1:] - 1, len(piece_seg) - 1]
    cells[first] = np.floor(a[piece_seg[first]]).astype(np.int64)
    cells[last] = np.floor(b[piece_seg[last]]).astype(np.int64)
    return piece_seg, cells[:, 0], cells[:, 1]
