"""Exact grid traversal of segments (edge_server.fusion.raycast)."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from edge_server.fusion.raycast import segment_cells

coord = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False, allow_infinity=False)


def _cells_by_sampling(
    a: np.ndarray, b: np.ndarray, res: float, origin: tuple[float, float]
) -> set[tuple[int, int]]:
    t = np.linspace(0.0, 1.0, 20001)[:, None]
    u = (a + t * (b - a) - np.asarray(origin)) / res
    # a sample within rounding of a grid line names either side at random: only clear samples count
    clear = np.all(np.abs(u - np.round(u)) > 1e-6, axis=1)
    cells = np.floor(u[clear]).astype(int)
    return {(int(c), int(r)) for c, r in cells}


def test_horizontal_segment_visits_each_cell_once_in_order() -> None:
    seg, cols, rows = segment_cells([[0.5, 0.5]], [[3.5, 0.5]], resolution_m=1.0)
    assert seg.tolist() == [0, 0, 0, 0]
    assert cols.tolist() == [0, 1, 2, 3]
    assert rows.tolist() == [0, 0, 0, 0]


def test_zero_length_segment_is_its_cell_and_origin_and_resolution_apply() -> None:
    seg, cols, rows = segment_cells([[2.3, 1.1]], [[2.3, 1.1]], resolution_m=0.5, origin_m=(1.0, 1.0))
    assert (seg.tolist(), cols.tolist(), rows.tolist()) == ([0], [2], [0])


def test_no_segments() -> None:
    seg, cols, rows = segment_cells(np.zeros((0, 2)), np.zeros((0, 2)), resolution_m=1.0)
    assert seg.size == cols.size == rows.size == 0


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(coord, coord, coord, coord), min_size=1, max_size=6), st.sampled_from([0.25, 1.0]))
def test_traversal_is_exact_and_4_connected(
    segments: list[tuple[float, float, float, float]], res: float
) -> None:
    arr = np.asarray(segments, dtype=float)
    starts, ends = arr[:, :2], arr[:, 2:]
    origin = (-1.0, 0.5)
    seg, cols, rows = segment_cells(starts, ends, resolution_m=res, origin_m=origin)
    for i in range(len(arr)):
        mine = seg == i
        path = list(zip(cols[mine].tolist(), rows[mine].tolist(), strict=True))
        cells = set(path)
        # Dense sampling finds a subset (it can miss slivers, never invent cells).
        assert _cells_by_sampling(starts[i], ends[i], res, origin) <= cells
        ca = np.floor((starts[i] - origin) / res).astype(int)
        cb = np.floor((ends[i] - origin) / res).astype(int)
        assert path[0] == tuple(ca) and path[-1] == tuple(cb)
        assert len(cells) <= abs(cb[0] - ca[0]) + abs(cb[1] - ca[1]) + 1
        for (c0, r0), (c1, r1) in itertools.pairwise(path):
            assert abs(c1 - c0) + abs(r1 - r0) <= 2  # neighbours (diagonal only through a corner)
