"""A fast front end to `PlanningWorld`'s exact validators for planners that check many single points and
short segments one at a time (`apf`'s steps, `rrtstar`'s OMPL callbacks).

A distance transform on a grid `k` times finer than the map gives certified bounds on the clearance of a
point to the blocked cells (outside the map counts as blocked): a point or segment whose lower bound is
positive is free, one with a sample strictly inside a blocked cell (radius 0) or certainly nearer than the
radius (radius > 0) is not; only the undecided ones go to the exact validators. The answers are those of
`world.points_free` / `world.segments_free`, just cheaper. Worlds with extra obstacles are always passed to
the exact validators.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from edge_server.planning.world import PlanningWorld
from shared.geometry import TOL_M

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_MAX_FINE_CELLS = 1 << 22  # the finer grid's size cap (4 M cells, 32 MB of float64)
_SNAP_CELLS = 1e-9  # a coordinate this near a grid line lies on it (as in `validate`)
_MIN_SLACK_CELLS = 0.02  # certified marching stops at smaller steps (and asks the exact validator)
_MAX_MARCH = 64


class FastValidator:
    """`points_free` / `segments_free` of `world`, answered from certified clearance bounds when they
    decide and from the exact validators otherwise.

    sample_cells: the spacing (in cells) at which segments are sampled for the bounds.
    """

    def __init__(self, world: PlanningWorld, *, sample_cells: float = 0.5) -> None:
        self.world = world
        self.sample_cells = float(sample_cells)
        self.res = world.resolution_m
        self.radius_cells = world.robot_radius_m / world.resolution_m
        self.enabled = not world.extra_obstacles
        h, w = world.blocked.shape
        self.k = next((k for k in (4, 2) if (h + 2) * (w + 2) * k * k <= _MAX_FINE_CELLS), 1)
        padded = np.pad(world.blocked, 1, constant_values=True)
        fine = np.repeat(np.repeat(padded, self.k, axis=0), self.k, axis=1)
        # distance (cells) from each fine centre to the nearest blocked fine centre; every blocked cell is
        # the union of its fine squares, each within half a fine diagonal of its centre
        self._centre_dist = np.asarray(ndimage.distance_transform_edt(~fine), dtype=float) / self.k
        self._half_diag = math.sqrt(0.5) / self.k
        self._tol_cells = (TOL_M + 1e-9) / self.res
        self.exact_calls = 0  # queries the bounds left to the exact validators (for profiling)

    def _bounds(self, c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(lower, upper) bounds, in cells, of the distance from points c (N, 2), in cell units from the
        map origin, to the blocked area (valid for points inside the padded map)."""
        k = self.k
        fine = np.floor((c + 1.0) * k).astype(np.int64)
        hf, wf = self._centre_dist.shape
        fine[:, 0] = np.clip(fine[:, 0], 0, wf - 1)
        fine[:, 1] = np.clip(fine[:, 1], 0, hf - 1)
        centre = (fine + 0.5) / k - 1.0
        off = np.hypot(c[:, 0] - centre[:, 0], c[:, 1] - centre[:, 1])
        d = self._centre_dist[fine[:, 1], fine[:, 0]]
        return d - off - self._half_diag, d + off

    def _classify(self, c: FloatArray) -> tuple[BoolArray, BoolArray]:
        """(certainly free, certainly not free) for points c (N, 2) in cell units."""
        h, w = self.world.blocked.shape
        inside = (c[:, 0] >= 0) & (c[:, 0] <= w) & (c[:, 1] >= 0) & (c[:, 1] <= h)
        lower, upper = self._bounds(c)
        r = self.radius_cells
        free = inside & (lower > r + self._tol_cells)
        if r > 0:
            hit = upper < r - self._tol_cells
        else:  # strictly inside a blocked cell (not on its boundary)
            cell = np.floor(c).astype(np.int64)
            on_line = np.any(np.abs(c - np.rint(c)) <= _SNAP_CELLS, axis=1)
            ok = inside & ~on_line & (cell[:, 0] < w) & (cell[:, 1] < h)
            hit = np.zeros(len(c), dtype=bool)
            hit[ok] = self.world.blocked[cell[ok, 1], cell[ok, 0]]
        return free, hit | ~inside

    def _to_cells(self, points: npt.ArrayLike) -> FloatArray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        cells: FloatArray = (p - self.world.origin) / self.res
        return cells

    def points_free(self, points: npt.ArrayLike) -> BoolArray:
        """(N,) each point (N, 2) metres is free, as `world.points_free` answers."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if not self.enabled or not np.all(np.isfinite(p)):
            self.exact_calls += len(p)
            return self.world.points_free(p)
        free, hit = self._classify(self._to_cells(p))
        out = free.copy()
        todo = np.flatnonzero(~free & ~hit)
        if len(todo):
            self.exact_calls += len(todo)
            out[todo] = self.world.points_free(p[todo])
        return out

    def _point_bounds(self, cx: float, cy: float) -> tuple[float, float]:
        """`_bounds` for one point (cell units), in plain Python (numpy's per-call cost dominates here)."""
        k = self.k
        hf, wf = self._centre_dist.shape
        i = min(max(math.floor((cy + 1.0) * k), 0), hf - 1)
        j = min(max(math.floor((cx + 1.0) * k), 0), wf - 1)
        off = math.hypot(cx - ((j + 0.5) / k - 1.0), cy - ((i + 0.5) / k - 1.0))
        d = self._centre_dist.item(i, j)
        return d - off - self._half_diag, d + off

    def _point_class(self, cx: float, cy: float, margin: float) -> int:
        """1: certainly free with `margin` cells to spare, -1: certainly not free, 0: undecided."""
        h, w = self.world.blocked.shape
        if not (0.0 <= cx <= w and 0.0 <= cy <= h):
            return -1
        lower, upper = self._point_bounds(cx, cy)
        r = self.radius_cells
        if lower > r + self._tol_cells + margin:
            return 1
        if r > 0:
            return -1 if upper < r - self._tol_cells else 0
        col, row = math.floor(cx), math.floor(cy)
        on_line = min(abs(cx - round(cx)), abs(cy - round(cy))) <= _SNAP_CELLS
        if not on_line and col < w and row < h and self.world.blocked.item(row, col):
            return -1
        return 0

    def point_free(self, x: float, y: float) -> bool:
        """One point (metres) is free, as `world.point_free` answers."""
        if self.enabled and math.isfinite(x) and math.isfinite(y):
            ox, oy = self.world.origin
            verdict = self._point_class((x - ox) / self.res, (y - oy) / self.res, 0.0)
            if verdict:
                return verdict > 0
        self.exact_calls += 1
        return self.world.point_free((x, y))

    def segments_free(self, starts: npt.ArrayLike, ends: npt.ArrayLike) -> BoolArray:
        """(S,) each segment starts[i]-ends[i] ((S, 2) metres) is free, as `world.segments_free` answers.

        A segment is certainly free when, sampled at spacing h, every sample's lower bound exceeds the
        radius by h/2 (the distance is 1-Lipschitz); certainly not when a sample is certainly not free.
        """
        a = np.asarray(starts, dtype=float).reshape(-1, 2)
        b = np.asarray(ends, dtype=float).reshape(-1, 2)
        if not self.enabled or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))) or a.shape != b.shape:
            self.exact_calls += len(a)
            return self.world.segments_free(a, b)
        ca, cb = self._to_cells(a), self._to_cells(b)
        length = np.hypot(*(cb - ca).T)
        n = int(min(256, max(1, math.ceil(float(length.max(initial=0.0)) / self.sample_cells))))
        t = np.linspace(0.0, 1.0, n + 1)
        samples = ca[:, None, :] + t[None, :, None] * (cb - ca)[:, None, :]  # (S, n + 1, 2)
        lower, _ = self._bounds(samples.reshape(-1, 2))
        free_pt, hit_pt = self._classify(samples.reshape(-1, 2))
        lower = lower.reshape(len(a), n + 1)
        free: BoolArray = np.all(
            lower > self.radius_cells + self._tol_cells + 0.5 * length[:, None] / n, axis=1
        )
        free &= np.all(free_pt.reshape(len(a), n + 1), axis=1)
        hit = np.any(hit_pt.reshape(len(a), n + 1), axis=1)
        out = free.copy()
        todo = np.flatnonzero(~free & ~hit)
        if len(todo):
            self.exact_calls += len(todo)
            out[todo] = self.world.segments_free(a[todo], b[todo])
        return out

    def segment_free(self, ax: float, ay: float, bx: float, by: float) -> bool:
        """One segment (metres) is free, as `world.segments_free` answers.

        Certified marching, in plain Python: a point whose lower bound exceeds the radius by s clears a
        disc of radius s, so the walk jumps s along the segment; it reaches the end (free) or stalls near an
        obstacle, and then the rest is sampled for a certain collision (not free) before the exact
        validator decides.
        """
        if self.enabled and all(map(math.isfinite, (ax, ay, bx, by))):
            ox, oy = self.world.origin
            cax, cay = (ax - ox) / self.res, (ay - oy) / self.res
            dx, dy = (bx - ax) / self.res, (by - ay) / self.res
            length = math.hypot(dx, dy)
            h, w = self.world.blocked.shape
            need = self.radius_cells + self._tol_cells
            pos = 0.0
            for _ in range(_MAX_MARCH):
                t = pos / length if length > 0 else 0.0
                cx, cy = cax + t * dx, cay + t * dy
                if not (0.0 <= cx <= w and 0.0 <= cy <= h):
                    return False  # outside the map
                slack = self._point_bounds(cx, cy)[0] - need
                if slack <= _MIN_SLACK_CELLS:
                    break
                pos += slack
                if pos >= length:
                    return True
            n = min(256, max(1, math.ceil((length - pos) / self.sample_cells)))
            for i in range(n + 1):
                t = (pos + (length - pos) * i / n) / length if length > 0 else 0.0
                if self._point_class(cax + t * dx, cay + t * dy, 0.0) < 0:
                    return False
        self.exact_calls += 1
        return bool(self.world.segments_free((ax, ay), (bx, by))[0])
