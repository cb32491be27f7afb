"""The base map on the fused grid: at the base map's own resolution a copy of it, at another one the same
area (origin shared, size rounded up) where a fused cell's base value is 100 if any base cell it overlaps
is blocked, else -1 if any is unknown, else 0."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from shared.maps.grid import OCCUPIED, UNKNOWN, OccupancyGrid


def resampled_base(base: OccupancyGrid, resolution_m: float) -> npt.NDArray[np.int8]:
    """(H', W') int8 base values on a grid of `resolution_m` over the same area (the module docstring)."""
    if resolution_m == base.resolution_m:
        return base.occupancy.copy()
    width_m, height_m = base.size_m
    w = max(1, math.ceil(width_m / resolution_m - 1e-9))
    h = max(1, math.ceil(height_m / resolution_m - 1e-9))
    ratio = resolution_m / base.resolution_m

    # Base cell ranges [lo, hi) overlapped by each fused cell, per axis.
    def ranges(n: int, n_base: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        k = np.arange(n)
        lo = np.clip(np.floor(k * ratio + 1e-9).astype(np.int64), 0, n_base)
        hi = np.clip(np.ceil((k + 1) * ratio - 1e-9).astype(np.int64), 0, n_base)
        return lo, np.maximum(hi, np.minimum(lo + 1, n_base))

    c_lo, c_hi = ranges(w, base.width)
    r_lo, r_hi = ranges(h, base.height)

    def any_in(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        sat = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), dtype=np.int64)  # summed-area table
        sat[1:, 1:] = mask.cumsum(0).cumsum(1)
        total = (
            sat[r_hi[:, None], c_hi[None, :]]
            - sat[r_lo[:, None], c_hi[None, :]]
            - sat[r_hi[:, None], c_lo[None, :]]
            + sat[r_lo[:, None], c_lo[None, :]]
        )
        return np.asarray(total > 0)

    out = np.zeros((h, w), dtype=np.int8)
    out[any_in(base.occupancy < 0)] = UNKNOWN
    out[any_in(base.blocked(unknown_is_blocked=False))] = OCCUPIED
    return out


__all__ = ["resampled_base"]
