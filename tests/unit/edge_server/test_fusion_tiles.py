"""Per-tile rectangle cover kept incrementally (edge_server.fusion.tiles)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge_server.fusion.tiles import TiledRectangles


def _paint(rects: list[tuple[int, int, int, int]], shape: tuple[int, int]) -> np.ndarray:
    count = np.zeros(shape, dtype=int)
    for c0, r0, c1, r1 in rects:
        count[r0:r1, c0:c1] += 1
    return count


edit = st.tuples(st.integers(0, 36), st.integers(0, 28), st.integers(1, 9), st.integers(1, 9), st.booleans())


@settings(max_examples=100, deadline=None)
@given(st.lists(edit, min_size=1, max_size=12), st.sampled_from([4, 8, 16]))
def test_incremental_cover_equals_from_scratch_over_random_edits(
    edits: list[tuple[int, int, int, int, bool]], tile: int
) -> None:
    shape = (30, 37)
    mask = np.zeros(shape, dtype=bool)
    tiled = TiledRectangles(shape, tile_cells=tile)
    for c, r, w, h, value in edits:
        before = mask.copy()
        mask[r : r + h, c : c + w] = value
        changed = mask != before
        untouched_before = {t: tiled.tile_rects(t) for t in tiled.tiles()}
        recomputed_total = tiled.tiles_recomputed_total
        recomputed = tiled.update(mask, changed)
        # Only the tiles holding a changed cell are recomputed ...
        rows, cols = np.nonzero(changed)
        expected_tiles = {(int(a) // tile, int(b) // tile) for a, b in zip(rows, cols, strict=True)}
        assert set(recomputed) == expected_tiles
        assert tiled.tiles_recomputed_total - recomputed_total == len(expected_tiles)
        for t, rects in untouched_before.items():
            if t not in expected_tiles:
                assert tiled.tile_rects(t) == rects
        # ... and the result equals a decomposition from scratch, covering the mask exactly once.
        assert tiled.rects() == TiledRectangles.from_mask(mask, tile_cells=tile).rects()
        paint = _paint(tiled.rects(), shape)
        assert paint.max(initial=0) <= 1
        np.testing.assert_array_equal(paint == 1, mask)


def test_rectangles_stay_inside_their_tile() -> None:
    mask = np.ones((10, 10), dtype=bool)
    tiled = TiledRectangles.from_mask(mask, tile_cells=4)
    assert len(tiled.tiles()) == 9
    for tr, tc in tiled.tiles():
        for c0, r0, c1, r1 in tiled.tile_rects((tr, tc)):
            assert tc * 4 <= c0 < c1 <= (tc + 1) * 4 and tr * 4 <= r0 < r1 <= (tr + 1) * 4


def test_no_change_recomputes_nothing_and_bad_shapes_are_rejected() -> None:
    tiled = TiledRectangles((8, 8), tile_cells=4)
    mask = np.zeros((8, 8), dtype=bool)
    assert tiled.update(mask, mask) == []
    assert tiled.tiles_recomputed_total == 0
    with pytest.raises(ValueError):
        tiled.update(np.zeros((4, 4), dtype=bool), np.zeros((4, 4), dtype=bool))
    with pytest.raises(ValueError):
        TiledRectangles((8, 8), tile_cells=0)
