"""Decomposition of a grid's blocked cells into few disjoint rectangles, turned into polygon obstacles.

Cell (col, row) is the square [origin_x + col·res, origin_x + (col+1)·res] × [origin_y + row·res, ...]:
y grows with the row index (docs/design.md, "Grid geometry").
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

from shared.geometry.convex import ConvexPolygon

Rect = tuple[int, int, int, int]
"""(col0, row0, col1, row1): the half-open cell ranges [col0, col1) × [row0, row1)."""


def _runs(mask: npt.NDArray[np.bool_]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(starts, ends) of the runs of True in a 1-D mask, half-open."""
    d = np.diff(np.concatenate(([0], mask.view(np.int8), [0])))
    return np.flatnonzero(d == 1).astype(np.int64), np.flatnonzero(d == -1).astype(np.int64)


def decompose_rectangles(blocked: npt.ArrayLike) -> list[Rect]:
    """Cover the True cells of `blocked` (H, W) bool exactly with disjoint rectangles.

    Greedy maximal merging in row-major scan order: from the first uncovered blocked cell, extend the
    rectangle along the row as far as blocked, uncovered cells go, then grow it down (increasing row)
    while the whole span of the next row is blocked. Returns (col0, row0, col1, row1) half-open cell
    ranges sorted by (row0, col0).

    Runs in one sweep over the rows with run-length encoded rows: a rectangle started above continues
    into a row iff its span is all blocked there (rectangles alive in one row never overlap in columns,
    so "uncovered" needs no check), and the row's remaining blocked runs start new rectangles. This is
    exactly the cell-by-cell greedy, at O(W) vectorised work per row.
    """
    b = np.ascontiguousarray(np.asarray(blocked, dtype=bool))
    if b.ndim != 2:
        raise ValueError(f"blocked must be 2-D, got shape {b.shape}")
    height, width = b.shape
    prefix = np.zeros((height, width + 1), dtype=np.int64)
    np.cumsum(b, axis=1, out=prefix[:, 1:])

    empty = np.empty(0, dtype=np.int64)
    open_c0, open_c1, open_r0 = empty, empty, empty
    done: list[npt.NDArray[np.int64]] = []  # (k, 4) blocks of finished rectangles
    for r in range(height):
        row = b[r]
        if open_c0.size:
            full = (prefix[r, open_c1] - prefix[r, open_c0]) == (open_c1 - open_c0)
            if not full.all():
                gone = ~full
                ended = np.full(int(gone.sum()), r, dtype=np.int64)
                done.append(np.stack([open_c0[gone], open_r0[gone], open_c1[gone], ended], 1))
                open_c0, open_c1, open_r0 = open_c0[full], open_c1[full], open_r0[full]
        if open_c0.size:
            cover = np.zeros(width + 1, dtype=np.int64)
            cover[open_c0] += 1  # starts are distinct, and so are ends: plain fancy-index updates suffice
            cover[open_c1] -= 1
            fresh = row & (np.cumsum(cover[:width]) == 0)
        elif row.any():
            fresh = row
        else:
            continue
        starts, ends = _runs(fresh)
        if starts.size:
            open_c0 = np.concatenate([open_c0, starts])
            open_c1 = np.concatenate([open_c1, ends])
            open_r0 = np.concatenate([open_r0, np.full(starts.size, r, dtype=np.int64)])
    if open_c0.size:
        done.append(np.stack([open_c0, open_r0, open_c1, np.full(open_c0.size, height)], 1))
    if not done:
        return []
    rects = np.concatenate(done, axis=0)
    rects = rects[np.lexsort((rects[:, 0], rects[:, 1]))]
    return [(int(c0), int(r0), int(c1), int(r1)) for c0, r0, c1, r1 in rects]


def rectangles_to_polygons(
    rects: Iterable[Rect],
    resolution_m: float = 1.0,
    origin_x_m: float = 0.0,
    origin_y_m: float = 0.0,
) -> list[ConvexPolygon]:
    """Axis-aligned `ConvexPolygon`s (metres) of cell rectangles (col0, row0, col1, row1), half-open."""
    if not resolution_m > 0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    return [
        ConvexPolygon.rectangle(
            origin_x_m + c0 * resolution_m,
            origin_y_m + r0 * resolution_m,
            origin_x_m + c1 * resolution_m,
            origin_y_m + r1 * resolution_m,
        )
        for c0, r0, c1, r1 in rects
    ]


def diagonal_pinch_corners(blocked: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """(P, 2) (col, row) indices of the grid corners where two blocked cells touch only diagonally.

    Grid corner (c, r) is the point shared by cells (c-1, r-1), (c, r-1), (c-1, r) and (c, r); only
    interior corners are reported. By the benchmark convention a path may not pass through these points,
    although rectangle obstacles only touch there.
    """
    b = np.asarray(blocked, dtype=bool)
    if b.ndim != 2:
        raise ValueError(f"blocked must be 2-D, got shape {b.shape}")
    a, bb, c, d = b[:-1, :-1], b[:-1, 1:], b[1:, :-1], b[1:, 1:]  # (r-1,c-1) (r-1,c) (r,c-1) (r,c)
    pinch = (a & d & ~bb & ~c) | (bb & c & ~a & ~d)
    rows, cols = np.nonzero(pinch)
    return np.stack([cols + 1, rows + 1], axis=1).astype(np.int64)
