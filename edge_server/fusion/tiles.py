"""Rectangles covering a boolean grid, kept per tile so that a change recomputes only the dirty tiles.

The grid is cut into tiles of `tile_cells` × `tile_cells` cells; each tile's True cells are covered by
`shared.geometry.decompose_rectangles` on that tile alone. Rectangles therefore never cross a tile
border: a shape spanning two tiles yields at least two rectangles, the price of touching only the tiles
a change reaches. The union of all rectangles is exactly the True cells, and they are disjoint.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from shared.geometry import Rect, decompose_rectangles

Tile = tuple[int, int]
"""(tile_row, tile_col): the tile covering rows [tr·T, (tr+1)·T) and columns [tc·T, (tc+1)·T)."""

BoolArray = npt.NDArray[np.bool_]


class TiledRectangles:
    """Per-tile rectangle cover of a (H, W) boolean mask, updated incrementally."""

    def __init__(self, shape: tuple[int, int], *, tile_cells: int = 16) -> None:
        if tile_cells < 1:
            raise ValueError(f"tile_cells must be >= 1, got {tile_cells}")
        self.shape = (int(shape[0]), int(shape[1]))
        self.tile_cells = int(tile_cells)
        self._rects: dict[Tile, list[Rect]] = {}
        self.tiles_recomputed_total = 0
        """How many tile decompositions `update` has run (a test hook and a cost metric)."""

    def tiles_of_cells(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> list[Tile]:
        """The distinct tiles (sorted) holding the cells (rows[i], cols[i])."""
        r = np.asarray(rows, dtype=np.int64).reshape(-1) // self.tile_cells
        c = np.asarray(cols, dtype=np.int64).reshape(-1) // self.tile_cells
        if r.size == 0:
            return []
        pairs = np.unique(np.stack([r, c], axis=1), axis=0)
        return [(int(tr), int(tc)) for tr, tc in pairs]

    def _decompose_tile(self, mask: BoolArray, tile: Tile) -> list[Rect]:
        t = self.tile_cells
        r0, c0 = tile[0] * t, tile[1] * t
        sub = mask[r0 : r0 + t, c0 : c0 + t]
        if not sub.any():
            return []
        return [(a + c0, b + r0, c + c0, d + r0) for a, b, c, d in decompose_rectangles(sub)]

    def update(self, mask: BoolArray, changed: BoolArray) -> list[Tile]:
        """Recompute the tiles where `changed` (H, W) bool has a True cell, from `mask` (H, W) bool.

        Returns the tiles recomputed, sorted.
        """
        if mask.shape != self.shape or changed.shape != self.shape:
            raise ValueError(f"mask {mask.shape} and changed {changed.shape} must have shape {self.shape}")
        rows, cols = np.nonzero(changed)
        tiles = self.tiles_of_cells(rows, cols)
        for tile in tiles:
            rects = self._decompose_tile(mask, tile)
            if rects:
                self._rects[tile] = rects
            else:
                self._rects.pop(tile, None)
        self.tiles_recomputed_total += len(tiles)
        return tiles

    def tile_rects(self, tile: Tile) -> list[Rect]:
        """The rectangles of one tile, in global (col0, row0, col1, row1) half-open cell ranges."""
        return list(self._rects.get(tile, ()))

    def tiles(self) -> list[Tile]:
        """The tiles holding at least one rectangle, sorted."""
        return sorted(self._rects)

    def rects(self) -> list[Rect]:
        """All rectangles, tile by tile in (tile_row, tile_col) order."""
        return [r for tile in sorted(self._rects) for r in self._rects[tile]]

    @classmethod
    def from_mask(cls, mask: BoolArray, *, tile_cells: int = 16) -> TiledRectangles:
        """A cover computed from scratch over every tile of `mask` (the reference `update` must match)."""
        out = cls((mask.shape[0], mask.shape[1]), tile_cells=tile_cells)
        out.update(mask, np.ones(mask.shape, dtype=bool))
        return out
