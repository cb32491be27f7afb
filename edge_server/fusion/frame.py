"""Where the fused grid lies in the map frame, and which of its cells one scan gives evidence of.

A scan's beams run from its origin to its hit points and free ends. Beams whose end lies outside the
grid are dropped, beams longer than `max_ray_length_m` are cut there (a hit beyond the cut only frees the
beam up to it), and hits inside one of the `ignore_hits_near` discs (other robots) give no hit evidence.
A hit point on a cell border belongs to the cell beyond it along the beam; within one scan a cell counts
once, and a hit beats a miss.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from edge_server.fusion.raycast import segment_cells
from shared.messages import Sightings

_HIT_NUDGE_CELLS = 1e-3  # a hit point on a cell border belongs to the cell beyond it along the beam

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GridFrame:
    """A grid of `width` × `height` cells of `resolution_m` whose cell (0, 0) starts at the origin."""

    width: int
    height: int
    resolution_m: float
    origin_x_m: float
    origin_y_m: float

    def in_map(self, cols: IntArray, rows: IntArray) -> npt.NDArray[np.bool_]:
        return np.asarray((cols >= 0) & (cols < self.width) & (rows >= 0) & (rows < self.height), dtype=bool)

    def cells_of(self, pts: FloatArray) -> tuple[IntArray, IntArray]:
        """(cols, rows) of the cells holding the (N, 2) points."""
        cols = np.floor((pts[:, 0] - self.origin_x_m) / self.resolution_m).astype(np.int64)
        rows = np.floor((pts[:, 1] - self.origin_y_m) / self.resolution_m).astype(np.int64)
        return cols, rows


@dataclass(frozen=True)
class ScanCells:
    """The flat cell indexes (row * width + col) one scan hit and freed, unique, disjoint."""

    hits: IntArray
    frees: IntArray


EMPTY = ScanCells(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


def origin_in_map(frame: GridFrame, s: Sightings) -> bool:
    """Whether the scan was taken on the grid (a scan from off it is ignored whole)."""
    oc, orow = frame.cells_of(np.array([[s.origin_x_m, s.origin_y_m]], dtype=np.float64))
    return bool(frame.in_map(oc, orow)[0])


def scan_cells(
    frame: GridFrame,
    s: Sightings,
    *,
    max_ray_length_m: float,
    ignore_hits_near: Sequence[tuple[float, float, float]] = (),
) -> ScanCells:
    """The cells scan `s` (taken on the grid: `origin_in_map`) hit and freed (the module docstring)."""
    origin = np.array([s.origin_x_m, s.origin_y_m], dtype=np.float64)
    ends, is_hit = _beam_ends(frame, s)
    if len(ends) == 0:
        return EMPTY
    # Cut beams to the maximum length: a hit beyond it only frees the beam up to the cut.
    delta = ends - origin
    length = np.hypot(delta[:, 0], delta[:, 1])
    too_long = length > max_ray_length_m
    if too_long.any():
        scale = max_ray_length_m / length[too_long]
        ends[too_long] = origin + delta[too_long] * scale[:, None]
        is_hit &= ~too_long
    if len(ignore_hits_near) and is_hit.any():
        discs = np.asarray(ignore_hits_near, dtype=np.float64).reshape(-1, 3)
        d2 = ((ends[:, None, :] - discs[None, :, :2]) ** 2).sum(axis=2)  # (beams, discs)
        is_hit &= ~(d2 <= discs[None, :, 2] ** 2).any(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where(length[:, None] > 0, delta / length[:, None], 0.0)
    hit_pts = ends[is_hit] + unit[is_hit] * (_HIT_NUDGE_CELLS * frame.resolution_m)
    hc, hr = frame.cells_of(hit_pts)
    hit_ok = frame.in_map(hc, hr)
    hit_flat = np.unique(hr[hit_ok] * frame.width + hc[hit_ok])

    _seg, cols, rows = segment_cells(
        np.broadcast_to(origin, ends.shape),
        ends,
        resolution_m=frame.resolution_m,
        origin_m=(frame.origin_x_m, frame.origin_y_m),
    )
    inside = frame.in_map(cols, rows)
    free_flat = np.unique(rows[inside] * frame.width + cols[inside])
    free_flat = np.setdiff1d(free_flat, hit_flat, assume_unique=True)  # a hit beats a miss
    return ScanCells(hit_flat, free_flat)


def _beam_ends(frame: GridFrame, s: Sightings) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """The scan's beam ends on the grid, hits first, and which of them are hits."""
    hits = np.asarray(s.hits, dtype=np.float64).reshape(-1, 2)
    free_ends = np.asarray(s.free_ends, dtype=np.float64).reshape(-1, 2)
    ends = np.concatenate([hits, free_ends])
    is_hit = np.concatenate([np.ones(len(hits), dtype=bool), np.zeros(len(free_ends), dtype=bool)])
    ec, er = frame.cells_of(ends)
    keep = frame.in_map(ec, er)
    return ends[keep], is_hit[keep]


__all__ = ["GridFrame", "ScanCells", "origin_in_map", "scan_cells"]
