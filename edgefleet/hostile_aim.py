"""Where `edgefleet.hostile`'s forged evidence aims, in the map frame: a target region of free cells as
far as the map allows from every point the genuine robots start from or may be sent to (so any change
there is the forgery's doing, not a robot's sensor), and free-beam ends that would clear a static wall."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Scenario

log = logging.getLogger("edgefleet.hostile")  # one logger for the hostile peer and its aiming

Point = tuple[float, float]

SENSOR_RANGE_M = 5.0  # the robots' range sensor (robot_agent AgentConfig.sensor_range_m)
TARGET_MARGIN_M = 2.0  # the target region lies farther than sensor range + this from every planned point
TARGET_SIZE_M = 3.0


@dataclass(frozen=True)
class Region:
    """An axis-aligned box of the map frame, metres."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float

    @property
    def centre(self) -> Point:
        return (self.x0_m + self.x1_m) / 2, (self.y0_m + self.y1_m) / 2

    def distance_m(self, x_m: float, y_m: float) -> float:
        """From the box to (x, y); 0 inside."""
        dx = max(self.x0_m - x_m, 0.0, x_m - self.x1_m)
        dy = max(self.y0_m - y_m, 0.0, y_m - self.y1_m)
        return math.hypot(dx, dy)

    def cell_mask(self, grid: OccupancyGrid) -> np.ndarray[Any, np.dtype[np.bool_]]:
        """(H, W) bool: the cells of `grid` whose centre lies inside the box."""
        xs = grid.origin_x_m + (np.arange(grid.width) + 0.5) * grid.resolution_m
        ys = grid.origin_y_m + (np.arange(grid.height) + 0.5) * grid.resolution_m
        in_x = (xs >= self.x0_m) & (xs <= self.x1_m)
        in_y = (ys >= self.y0_m) & (ys <= self.y1_m)
        return np.asarray(in_y[:, None] & in_x[None, :])

    def cell_centres(self, grid: OccupancyGrid) -> list[Point]:
        """The centres of `grid`'s cells inside the box, row by row."""
        rows, cols = np.nonzero(self.cell_mask(grid))
        centres = grid.cell_center(np.stack([cols, rows], axis=1))
        return [(float(x), float(y)) for x, y in centres]

    def as_json(self) -> dict[str, float]:
        return {"x0_m": self.x0_m, "y0_m": self.y0_m, "x1_m": self.x1_m, "y1_m": self.y1_m}


def planned_points(scenario: Scenario, robot_ids: Sequence[str]) -> list[Point]:
    """Where the genuine robots `robot_ids` start and may be sent: their starts, their goals, every
    station (the edge's task generator sends robots from station to station)."""
    pts: list[Point] = []
    for r in scenario.robots:
        if r.robot_id in robot_ids:
            pts.append((r.start[0], r.start[1]))
            if r.goal is not None:
                pts.append(r.goal)
    pts += [s.position for s in scenario.stations]
    return pts


def choose_target(
    grid: OccupancyGrid,
    avoid: Sequence[Point],
    *,
    size_m: float = TARGET_SIZE_M,
    min_distance_m: float = SENSOR_RANGE_M + TARGET_MARGIN_M,
) -> Region | None:
    """The square of `size_m` of free base-map cells farthest (the nearest point counts) from the points
    `avoid`; None when the map has no such square. Logs a warning when even the best lies within
    `min_distance_m` of one. Ties go to the lowest row, then column (deterministic)."""
    res = grid.resolution_m
    k = max(1, round(size_m / res))
    free = (grid.occupancy >= 0) & (grid.occupancy < 50)
    h, w = free.shape
    if h < k or w < k:
        return None
    sat = np.zeros((h + 1, w + 1), dtype=np.int64)  # summed-area table of the free cells
    sat[1:, 1:] = free.cumsum(0).cumsum(1)
    counts = sat[k:, k:] - sat[:-k, k:] - sat[k:, :-k] + sat[:-k, :-k]  # (h-k+1, w-k+1) windows
    rows, cols = np.nonzero(counts == k * k)
    if len(rows) == 0:
        return None
    x0 = grid.origin_x_m + cols * res
    y0 = grid.origin_y_m + rows * res
    if avoid:
        pts = np.asarray(avoid, dtype=np.float64).reshape(-1, 2)
        dx = np.maximum(
            np.maximum(x0[:, None] - pts[None, :, 0], pts[None, :, 0] - (x0[:, None] + k * res)), 0
        )
        dy = np.maximum(
            np.maximum(y0[:, None] - pts[None, :, 1], pts[None, :, 1] - (y0[:, None] + k * res)), 0
        )
        nearest = np.hypot(dx, dy).min(axis=1)
    else:
        nearest = np.full(len(rows), math.inf)
    best = int(np.argmax(nearest))  # the first maximum: lowest row, then column
    if nearest[best] <= min_distance_m:
        log.warning(
            "the farthest free %.1f m square lies %.1f m from a planned point (wanted > %.1f m)",
            k * res,
            nearest[best],
            min_distance_m,
        )
    return Region(float(x0[best]), float(y0[best]), float(x0[best] + k * res), float(y0[best] + k * res))


def wall_clearing_ends(
    grid: OccupancyGrid, origin: Point, *, beams: int = 32, max_range_m: float = SENSOR_RANGE_M
) -> list[Point]:
    """Free-beam end points from `origin` that lie just past a static obstacle of the base map (the beam
    runs through it), within `max_range_m`: evidence that would clear a wall. One per beam that crosses
    one, of `beams` evenly spread directions."""
    blocked = grid.blocked(unknown_is_blocked=False)
    step_m = grid.resolution_m / 4
    radii = np.arange(step_m, max_range_m + 1e-9, step_m)
    ends: list[Point] = []
    for a in np.linspace(0.0, 2 * math.pi, beams, endpoint=False):
        xy = np.stack([origin[0] + radii * math.cos(a), origin[1] + radii * math.sin(a)], axis=1)
        cr = grid.world_to_cell(xy)
        inside = grid.in_bounds(cr)
        n_in = int(np.argmin(inside)) if not inside.all() else len(radii)  # samples before leaving the map
        if n_in == 0:
            continue
        hit = blocked[cr[:n_in, 1], cr[:n_in, 0]]
        if not hit.any():
            continue
        first_wall = int(np.argmax(hit))
        past = np.nonzero(~hit[first_wall:])[0]
        if len(past) == 0:
            continue
        i = min(n_in - 1, first_wall + int(past[0]) + 1)  # a step into the free cell beyond the wall
        ends.append((float(xy[i, 0]), float(xy[i, 1])))
    return ends


__all__ = [
    "SENSOR_RANGE_M",
    "Point",
    "Region",
    "choose_target",
    "planned_points",
    "wall_clearing_ends",
]
