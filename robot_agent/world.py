"""Ground truth of the simulated floor: the map's obstacles, hidden obstacles the map does not show, and
moving obstacles (other robots). The simulator checks collisions against it and the range sensor casts
its beams into it.

Lengths are metres in the map frame. Obstacle interiors are open: a footprint that only touches an
obstacle does not collide.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from robot_agent import kernels
from shared.geometry.shapes import (
    TOL_M,
    Circle,
    ConvexPolygon,
    Obstacle,
    ObstacleSet,
    box_distances,
    is_box,
)
from shared.maps.grid import OccupancyGrid

FloatArray = npt.NDArray[np.float64]


def _bounds_array(obstacles: Sequence[Obstacle]) -> FloatArray:
    """(O, 4) rows (xmin, ymin, xmax, ymax)."""
    return np.array([o.bounds() for o in obstacles], dtype=np.float64).reshape(-1, 4)


_LB_CELL_M = 0.5


def _cell_lower_bounds(
    bounds: FloatArray, area: tuple[float, float, float, float], cell_m: float
) -> FloatArray:
    """(I, J) for the cells of `cell_m` over `area` (x0, y0, x1, y1): the smallest distance from the
    cell's rectangle to any of the boxes `bounds` (O, 4) (0 where one overlaps it). Read-only, made once
    per distinct obstacle set: every agent of a process has two worlds on the same map."""
    return _cell_lower_bounds_of(bounds.tobytes(), len(bounds), area, cell_m)


@functools.lru_cache(maxsize=8)
def _cell_lower_bounds_of(
    bounds_bytes: bytes, n: int, area: tuple[float, float, float, float], cell_m: float
) -> FloatArray:
    bounds = np.frombuffer(bounds_bytes, dtype=np.float64).reshape(n, 4)
    x0, y0, x1, y1 = area
    ni, nj = max(1, math.ceil((x1 - x0) / cell_m)), max(1, math.ceil((y1 - y0) / cell_m))
    cx0 = x0 + cell_m * np.arange(ni)
    cy0 = y0 + cell_m * np.arange(nj)
    # per axis, the gap between each cell column (row) and each box: (I, O) and (J, O)
    gx = np.maximum(
        np.maximum(bounds[None, :, 0] - (cx0[:, None] + cell_m), cx0[:, None] - bounds[None, :, 2]), 0.0
    )
    gy = np.maximum(
        np.maximum(bounds[None, :, 1] - (cy0[:, None] + cell_m), cy0[:, None] - bounds[None, :, 3]), 0.0
    )
    out = np.full((ni, nj), np.inf)
    for o in range(len(bounds)):  # (I, J) per box: memory stays at one plane
        np.minimum(out, np.hypot(gx[:, o, None], gy[None, :, o]), out=out)
    out.flags.writeable = False
    return out


class SimWorld:
    """Static obstacles (the grid's blocked cells merged into rectangles, plus `obstacles` the map does not
    show), dynamic discs set each tick with `set_dynamic` (or `set_dynamic_discs`), and, when a grid is
    given, its border.

    Cells that are occupied or unknown count as blocked. Outside the grid's rectangle is solid.
    """

    def __init__(
        self,
        grid: OccupancyGrid | None = None,
        obstacles: Sequence[Obstacle] = (),
        *,
        border_thickness_m: float = 1.0,
    ) -> None:
        self.grid = grid
        self.hidden_obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        map_obstacles: list[ConvexPolygon] = []
        border: list[ConvexPolygon] = []
        self.bounds_m: tuple[float, float, float, float] | None = None
        if grid is not None:
            map_obstacles = grid.obstacles()
            width_m, height_m = grid.size_m
            x0, y0 = grid.origin_x_m, grid.origin_y_m
            x1, y1 = x0 + width_m, y0 + height_m
            self.bounds_m = (x0, y0, x1, y1)
            t = border_thickness_m
            # Four walls just outside the map, so beams and distances see its edge like any obstacle.
            border = [
                ConvexPolygon.rectangle(x0 - t, y0 - t, x1 + t, y0),
                ConvexPolygon.rectangle(x0 - t, y1, x1 + t, y1 + t),
                ConvexPolygon.rectangle(x0 - t, y0, x0, y1),
                ConvexPolygon.rectangle(x1, y0, x1 + t, y1),
            ]
        self.map_obstacles: tuple[ConvexPolygon, ...] = tuple(map_obstacles)
        self._static: tuple[Obstacle, ...] = (*self.map_obstacles, *self.hidden_obstacles, *border)
        # the sensor's ray cast: boxes and discs in one compiled loop, any other shape through numpy
        boxes: list[Obstacle] = []
        circles: list[Circle] = []
        others: list[Obstacle] = []
        for o in self._static:  # one pass: a large map decomposes into thousands of rectangles
            if isinstance(o, Circle):
                circles.append(o)
            elif isinstance(o, ConvexPolygon) and is_box(o):
                boxes.append(o)
            else:
                others.append(o)
        self._ray_boxes = _bounds_array(boxes)
        self._ray_circles = np.array([(c.center_x_m, c.center_y_m, c.radius_m) for c in circles]).reshape(
            -1, 3
        )
        self._ray_others = ObstacleSet(others) if others else None
        self._static_bounds = _bounds_array(self._static)
        self._discs: FloatArray = np.zeros((0, 3))  # moving discs: rows (x_m, y_m, radius_m)
        # per cell of _LB_CELL_M over the map: a lower bound of the distance from any point of the cell
        # to the static obstacles (their boxes' distance to the cell), so most collision checks end at once
        self._static_lb: FloatArray | None = None
        if self.bounds_m is not None and len(self._static):
            self._static_lb = _cell_lower_bounds(self._static_bounds, self.bounds_m, _LB_CELL_M)
        self._use_cell_bounds = True

    @property
    def cell_bounds(self) -> bool:
        """Whether collision checks ask the per-cell lower bounds first (a world without a map has none).
        A shortcut only: set it False to check or time the exact search alone; the answers are the same."""
        return self._use_cell_bounds and self._static_lb is not None

    @cell_bounds.setter
    def cell_bounds(self, on: bool) -> None:
        self._use_cell_bounds = on

    @property
    def static_obstacles(self) -> tuple[Obstacle, ...]:
        """The map's obstacles and the hidden ones (not the border walls)."""
        return (*self.map_obstacles, *self.hidden_obstacles)

    @property
    def dynamic_obstacles(self) -> tuple[Circle, ...]:
        return tuple(Circle(float(x), float(y), float(r)) for x, y, r in self._discs)

    def set_dynamic(self, circles: Sequence[Circle]) -> None:
        """Replace the moving obstacles (other robots' footprints; leave out the robot that asks)."""
        self.set_dynamic_discs(np.array([(c.center_x_m, c.center_y_m, c.radius_m) for c in circles]))

    def set_dynamic_discs(self, discs: npt.ArrayLike) -> None:
        """Replace the moving obstacles by discs (D, 3) rows (x_m, y_m, radius_m), radii > 0 (as
        `set_dynamic`, without a `Circle` per disc: a robot in a big fleet sets them every tick)."""
        arr = np.array(discs, dtype=np.float64).reshape(-1, 3)
        if len(arr) and not (np.isfinite(arr).all() and (arr[:, 2] > 0).all()):
            raise ValueError("moving discs need finite centres and radii > 0")
        self._discs = arr

    def _nearest_disc(self, x_m: float, y_m: float, limit_m: float) -> float:
        """Smallest signed distance from the point to the moving discs, or `limit_m` if none is nearer."""
        if not len(self._discs):
            return limit_m
        c = self._discs
        return min(limit_m, float((np.hypot(c[:, 0] - x_m, c[:, 1] - y_m) - c[:, 2]).min()))

    def _outside_map_m(self, x_m: float, y_m: float) -> float:
        """How far the point lies outside the map rectangle (0 inside, or when there is no map)."""
        if self.bounds_m is None:
            return 0.0
        x0, y0, x1, y1 = self.bounds_m
        dx = max(x0 - x_m, 0.0, x_m - x1)
        dy = max(y0 - y_m, 0.0, y_m - y1)
        return math.hypot(dx, dy)

    def _nearest(
        self, obstacles: Sequence[Obstacle], bounds: FloatArray, x_m: float, y_m: float, limit_m: float
    ) -> float:
        """Smallest signed distance from the point to the obstacles, or `limit_m` if none is nearer.

        Obstacles are visited in order of their bounding-box distance and the search stops once a box is
        farther than the best distance found, so only a few exact distances are computed."""
        if not len(obstacles):
            return limit_m
        box_d = box_distances(bounds, x_m, y_m)
        near = np.flatnonzero(box_d < limit_m)
        best = limit_m
        point = np.array([[x_m, y_m]])
        for i in near[np.argsort(box_d[near], kind="stable")]:
            if box_d[i] >= best:
                break
            best = min(best, float(obstacles[i].signed_distance(point)[0]))
        return best

    def _static_clear(self, x_m: float, y_m: float, radius_m: float) -> bool:
        """Whether the static obstacles are known to lie `radius_m` or more from the point (inside the
        map) by the cell bounds alone; False means: look."""
        lb = self._static_lb
        if lb is None or self.bounds_m is None or not self._use_cell_bounds:
            return False
        i = min(int((x_m - self.bounds_m[0]) / _LB_CELL_M), lb.shape[0] - 1)
        j = min(int((y_m - self.bounds_m[1]) / _LB_CELL_M), lb.shape[1] - 1)
        return bool(lb[i, j] >= radius_m)

    def clearance(self, x_m: float, y_m: float) -> float:
        """Signed distance in metres from the point to the nearest obstacle surface or map edge (negative
        inside an obstacle or outside the map); inf in an empty unbounded world."""
        outside_m = self._outside_map_m(x_m, y_m)
        if outside_m > 0.0:
            return -outside_m
        best = self._nearest(self._static, self._static_bounds, x_m, y_m, math.inf)
        return self._nearest_disc(x_m, y_m, best)

    def collides(self, x_m: float, y_m: float, radius_m: float) -> bool:
        """Whether a disc footprint of `radius_m` at the point overlaps an obstacle's interior or leaves
        the map (touching is no collision)."""
        if self._outside_map_m(x_m, y_m) > 0.0:
            return True
        if not self._static_clear(x_m, y_m, radius_m):
            best = self._nearest(self._static, self._static_bounds, x_m, y_m, radius_m)
            if best < radius_m:
                return True
        return self._nearest_disc(x_m, y_m, radius_m) < radius_m

    def ray_cast(self, origin: npt.ArrayLike, angles_rad: npt.ArrayLike, max_range_m: float) -> FloatArray:
        """(K,) metres along each ray from `origin` (2,) at map-frame `angles_rad` (K,) to the nearest
        obstacle or map edge; inf when nothing lies within `max_range_m`; 0 from inside an obstacle or
        outside the map.

        Each ray only tests the obstacles whose bounding box overlaps the ray's own box (culling)."""
        o = np.asarray(origin, dtype=np.float64).reshape(2)
        angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
        if self._outside_map_m(float(o[0]), float(o[1])) > 0.0:
            return np.zeros(len(angles))
        dir_x, dir_y = np.cos(angles), np.sin(angles)
        discs = np.concatenate((self._ray_circles, self._discs)) if len(self._ray_circles) else self._discs
        out = kernels.ray_cast_boxes_discs(
            (o[0], o[1]), dir_x, dir_y, self._ray_boxes, discs, max_range_m, tol_m=TOL_M
        )
        if self._ray_others is not None:
            out = np.minimum(out, self._ray_others.ray_cast_unit(o, dir_x, dir_y, max_range_m))
        return out


__all__ = ["SimWorld"]
