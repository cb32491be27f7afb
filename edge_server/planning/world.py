"""What every planner plans on: the map for one robot radius, with exact validation of points and segments.

A `PlanningWorld` holds the occupancy grid (unknown cells blocked), extra convex obstacles (discovered
by robots, not on the map), the robot radius, and derived views: the inflated grid that graph searches
run on, the convex obstacles (merged rectangles of the grid plus the extra ones) that the energy of the
SA planner is built from, and the exact validators every returned path must pass.

Exactness: with radius 0 a segment is checked cell by cell against the grid (`validate.grid_segments_free`:
it may touch obstacle boundaries but not enter a blocked cell or pass between two diagonally touching
blocked cells); with a radius r > 0 its distance to every blocked cell and obstacle must be >= r
(`validate.segments_clear_of_rects`, `validate.segments_clear_of_obstacles`). Outside the map counts as
blocked.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from edge_server.planning import validate
from shared.geometry import DEFAULT_CORNER_STEP_RAD, ConvexPolygon, Obstacle, decompose_rectangles
from shared.maps.grid import OccupancyGrid

FloatArray = npt.NDArray[np.float64]


class PlanningWorld:
    """The map, as one robot of radius `robot_radius_m` must see it."""

    def __init__(
        self,
        grid: OccupancyGrid,
        *,
        robot_radius_m: float = 0.0,
        extra_obstacles: Sequence[Obstacle] = (),
    ) -> None:
        if not (math.isfinite(robot_radius_m) and robot_radius_m >= 0):
            raise ValueError(f"robot_radius_m must be a finite number >= 0, got {robot_radius_m}")
        self.grid = grid
        self.robot_radius_m = float(robot_radius_m)
        self.extra_obstacles: tuple[Obstacle, ...] = tuple(extra_obstacles)
        self.blocked = grid.blocked(unknown_is_blocked=True)
        self.resolution_m = grid.resolution_m
        self.origin = np.array([grid.origin_x_m, grid.origin_y_m])
        w, h = grid.size_m
        self.bounds = (grid.origin_x_m, grid.origin_y_m, grid.origin_x_m + w, grid.origin_y_m + h)
        self._convex_cache: dict[tuple[float, float], list[ConvexPolygon]] = {}
        self.base: PlanningWorld | None = None  # `with_obstacles`: the same grid and radius, no extras

    def with_obstacles(self, extra_obstacles: Sequence[Obstacle]) -> PlanningWorld:
        """This world (which must have no extra obstacles) plus `extra_obstacles`. The new world shares
        what depends on the grid and the radius alone (its rectangles, validator, inflated search cells
        and the graph searches' free cells), computed once here, so a map that changes only by discovered
        obstacles costs only their share per version."""
        if self.extra_obstacles:
            raise ValueError("with_obstacles needs a world without extra obstacles")
        world = PlanningWorld(self.grid, robot_radius_m=self.robot_radius_m, extra_obstacles=extra_obstacles)
        world.base = self
        return world

    def plus(self, more: Sequence[Obstacle]) -> PlanningWorld:
        """This world with `more` obstacles besides its own (itself when there are none), sharing the
        base map's tables as `with_obstacles` does."""
        if not more:
            return self
        base = self.base
        if base is None:
            base = (
                self
                if not self.extra_obstacles
                else PlanningWorld(self.grid, robot_radius_m=self.robot_radius_m)
            )
        return base.with_obstacles((*self.extra_obstacles, *more))

    # ---- derived views -------------------------------------------------------------------------
    @functools.cached_property
    def rects_m(self) -> FloatArray:
        """(R, 4) the blocked cells as disjoint rectangles [x0, y0, x1, y1] in metres."""
        if self.base is not None:
            return self.base.rects_m
        rects = decompose_rectangles(self.blocked)
        if not rects:
            return np.zeros((0, 4))
        r = np.asarray(rects, dtype=float)  # (col0, row0, col1, row1), half-open
        res = self.resolution_m
        ox, oy = self.origin
        return np.stack([ox + r[:, 0] * res, oy + r[:, 1] * res, ox + r[:, 2] * res, oy + r[:, 3] * res], 1)

    @functools.cached_property
    def grid_validator(self) -> validate.GridValidator:
        """The radius-0 cell-exact validator of this world's grid, built once (planners share it)."""
        if self.base is not None:
            return self.base.grid_validator
        return validate.GridValidator(self.blocked, self.resolution_m, self.origin)

    @functools.cached_property
    def search_blocked(self) -> npt.NDArray[np.bool_]:
        """(H, W) cells a graph search must avoid: blocked, or (radius > 0) a centre nearer than the radius
        to a blocked cell, plus cells whose centre is not free of the extra obstacles.

        The distance is from the centre to the square of the nearest blocked cell by centre distance
        (the Euclidean distance transform's nearest cell): exact in straight corridors, an estimate
        near corners; graph-search paths are validated exactly afterwards.
        """
        if self.base is not None:
            return self.base.search_blocked | ~self.centres_clear_of_extra()
        out = self.blocked.copy()
        if self.robot_radius_m > 0 and self.blocked.any():
            _, (rows, cols) = ndimage.distance_transform_edt(~self.blocked, return_indices=True)
            h, w = self.blocked.shape
            rr, cc = np.mgrid[0:h, 0:w]
            dy = np.maximum(np.abs(rows - rr) - 0.5, 0.0)
            dx = np.maximum(np.abs(cols - cc) - 0.5, 0.0)
            out |= np.hypot(dx, dy) * self.resolution_m < self.robot_radius_m
        if self.extra_obstacles:
            out |= ~self.centres_clear_of_extra()
        return out

    def centres_clear_of_extra(self) -> npt.NDArray[np.bool_]:
        """(H, W) the cell centres at least the robot radius from every extra obstacle."""
        centres = self.cell_centres().reshape(-1, 2)
        free = validate.points_clear_of_obstacles(self.extra_obstacles, centres, self.robot_radius_m)
        return free.reshape(self.blocked.shape)

    def cell_centres(self) -> FloatArray:
        """(H, W, 2) the centre of every cell in metres."""
        h, w = self.blocked.shape
        cols, rows = np.meshgrid(np.arange(w), np.arange(h))
        centres: FloatArray = (
            np.stack([cols, rows], -1).astype(float) * self.resolution_m + self.origin + self.resolution_m / 2
        )
        return centres

    def convex_obstacles(
        self, inflate_m: float = 0.0, *, corner_step_rad: float = DEFAULT_CORNER_STEP_RAD
    ) -> list[ConvexPolygon]:
        """The grid's rectangles and the extra obstacles as convex polygons, each inflated by `inflate_m`
        (conservatively: the polygons contain the Minkowski sums with the disc; each corner's arc becomes
        tangent segments of at most `corner_step_rad`, so π/2 keeps a rectangle a rectangle)."""
        key = (inflate_m, corner_step_rad)
        if key not in self._convex_cache:
            polys: list[ConvexPolygon] = [ConvexPolygon.rectangle(*r) for r in self.rects_m]
            for ob in self.extra_obstacles:
                polys.append(ob if isinstance(ob, ConvexPolygon) else ob.as_polygon(16))
            if inflate_m > 0:
                polys = [p.inflated(inflate_m, max_corner_step_rad=corner_step_rad) for p in polys]
            self._convex_cache[key] = polys
        return list(self._convex_cache[key])

    # ---- cells ---------------------------------------------------------------------------------
    def cell_of(self, xy: npt.ArrayLike) -> tuple[int, int]:
        """(col, row) of the cell holding the point (may lie outside the grid)."""
        c = self.grid.world_to_cell(xy)[0]
        return int(c[0]), int(c[1])

    def cell_centre(self, col: int, row: int) -> tuple[float, float]:
        x, y = self.grid.cell_center([[col, row]])[0]
        return float(x), float(y)

    # ---- exact validation ----------------------------------------------------------------------
    def in_bounds(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(N,) the points lie in the map, at least the robot radius inside its border."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        r = self.robot_radius_m
        x0, y0, x1, y1 = self.bounds
        return (p[:, 0] >= x0 + r) & (p[:, 0] <= x1 - r) & (p[:, 1] >= y0 + r) & (p[:, 1] <= y1 - r)

    def points_free(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(N,) a robot centred at each point is collision-free (it may touch obstacle boundaries)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        ok: npt.NDArray[np.bool_] = self.in_bounds(p) & np.all(np.isfinite(p), axis=1)
        if not ok.any():
            return ok
        if self.robot_radius_m == 0:
            ok[ok] = self.grid_validator.points_free(p[ok])
        else:
            ok[ok] = validate.points_clear_of_rects(self.rects_m, p[ok], self.robot_radius_m)
        if self.extra_obstacles and ok.any():
            ok[ok] = validate.points_clear_of_obstacles(self.extra_obstacles, p[ok], self.robot_radius_m)
        return ok

    def point_free(self, point: npt.ArrayLike) -> bool:
        return bool(self.points_free(point)[0])

    def segments_free(self, starts: npt.ArrayLike, ends: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(S,) each segment is collision-free for the robot, checked exactly (see the module docstring)."""
        a = np.asarray(starts, dtype=float).reshape(-1, 2)
        b = np.asarray(ends, dtype=float).reshape(-1, 2)
        ok: npt.NDArray[np.bool_] = self.points_free(a) & self.points_free(b)
        if not ok.any():
            return ok
        if self.robot_radius_m == 0:
            ok[ok] = self.grid_validator.segments_free(a[ok], b[ok])
        else:
            ok[ok] = validate.segments_clear_of_rects(self.rects_m, a[ok], b[ok], self.robot_radius_m)
        if self.extra_obstacles and ok.any():
            ok[ok] = validate.segments_clear_of_obstacles(
                self.extra_obstacles, a[ok], b[ok], self.robot_radius_m
            )
        return ok

    def path_valid(self, waypoints: npt.ArrayLike) -> bool:
        """The polyline (P, 2) is collision-free segment by segment (and has finite points)."""
        w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if len(w) == 0 or not np.all(np.isfinite(w)):
            return False
        if len(w) == 1:
            return bool(self.points_free(w)[0])
        return bool(np.all(self.segments_free(w[:-1], w[1:])))

    def paths_valid(self, paths: Sequence[npt.ArrayLike]) -> list[bool]:
        """`path_valid` of every path, from one exact check of all their segments together (the per-call
        cost of the exact tests is paid once, not once per path)."""
        arrays = [np.asarray(p, dtype=float).reshape(-1, 2) for p in paths]
        multi = [a for a in arrays if len(a) >= 2]
        seg_ok = np.zeros(0, dtype=bool)
        if multi:
            starts = np.concatenate([a[:-1] for a in multi])
            ends = np.concatenate([a[1:] for a in multi])
            finite = np.isfinite(starts).all(1) & np.isfinite(ends).all(1)
            seg_ok = finite.copy()
            if finite.any():
                seg_ok[finite] = self.segments_free(starts[finite], ends[finite])
        out = []
        k = 0
        for a in arrays:
            if len(a) < 2:
                out.append(self.path_valid(a))
                continue
            out.append(bool(seg_ok[k : k + len(a) - 1].all()))
            k += len(a) - 1
        return out

    def first_invalid_segment(self, waypoints: npt.ArrayLike) -> int | None:
        """Index i of the first segment (w[i], w[i+1]) that fails validation, or None."""
        w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        bad = np.flatnonzero(~self.segments_free(w[:-1], w[1:]))
        return int(bad[0]) if len(bad) else None
