"""The occupancy grid every loader returns and the planner, the fusion and the simulator share.

Convention (docs/design.md, "Grid geometry"): cell (col, row) is the closed square
[origin_x + col·res, origin_x + (col+1)·res] × [origin_y + row·res, origin_y + (row+1)·res];
y grows with the row index. Values follow ROS: 0 free, 100 occupied, -1 unknown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from shared.geometry import (
    TOL_M,
    ConvexPolygon,
    decompose_rectangles,
    diagonal_pinch_corners,
    rectangles_to_polygons,
)

FREE = 0
OCCUPIED = 100
UNKNOWN = -1

_PINCH_SEAL_FRACTION = 1e-6  # half-diagonal of a pinch seal, as a fraction of the cell size


@dataclass(frozen=True)
class OccupancyGrid:
    """A 2-D occupancy grid in the map frame.

    occupancy: (H, W) int8, row-major, row 0 at `origin_y_m`.
    """

    occupancy: npt.NDArray[np.int8]
    resolution_m: float = 1.0
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        if self.occupancy.ndim != 2:
            raise ValueError(f"occupancy must be 2-D, got shape {self.occupancy.shape}")
        if not (self.resolution_m > 0 and np.isfinite(self.resolution_m)):
            raise ValueError(f"resolution_m must be a positive finite number, got {self.resolution_m}")

    @property
    def height(self) -> int:
        return int(self.occupancy.shape[0])

    @property
    def width(self) -> int:
        return int(self.occupancy.shape[1])

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the map in metres."""
        return self.width * self.resolution_m, self.height * self.resolution_m

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): the area the map covers, metres in the map frame."""
        width_m, height_m = self.size_m
        return self.origin_x_m, self.origin_y_m, self.origin_x_m + width_m, self.origin_y_m + height_m

    def blocked(self, *, unknown_is_blocked: bool = True) -> npt.NDArray[np.bool_]:
        """(H, W) bool: cells a robot may not enter."""
        occ = self.occupancy >= OCCUPIED // 2
        if unknown_is_blocked:
            occ |= self.occupancy < 0
        return occ

    def world_to_cell(self, xy: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """(N, 2) metres -> (N, 2) integer (col, row); may lie outside the grid."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        col = np.floor((pts[:, 0] - self.origin_x_m) / self.resolution_m)
        row = np.floor((pts[:, 1] - self.origin_y_m) / self.resolution_m)
        return np.stack([col, row], axis=1).astype(np.int64)

    def cell_center(self, col_row: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(N, 2) integer (col, row) -> (N, 2) metres of the cell centres."""
        cr = np.asarray(col_row, dtype=float).reshape(-1, 2)
        x = self.origin_x_m + (cr[:, 0] + 0.5) * self.resolution_m
        y = self.origin_y_m + (cr[:, 1] + 0.5) * self.resolution_m
        return np.stack([x, y], axis=1)

    def in_bounds(self, col_row: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        cr = np.asarray(col_row).reshape(-1, 2)
        return (cr[:, 0] >= 0) & (cr[:, 0] < self.width) & (cr[:, 1] >= 0) & (cr[:, 1] < self.height)

    def is_free_point(self, xy: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(N,) bool: the point lies in a free cell inside the map."""
        cr = self.world_to_cell(xy)
        ok = self.in_bounds(cr)
        free = np.zeros(len(cr), dtype=bool)
        blocked = self.blocked()
        free[ok] = ~blocked[cr[ok, 1], cr[ok, 0]]
        return free

    def obstacles(
        self, *, unknown_is_blocked: bool = True, seal_diagonal_pinches: bool = False
    ) -> list[ConvexPolygon]:
        """The blocked cells as disjoint axis-aligned rectangles in metres (greedy maximal merging,
        `shared.geometry.decompose_rectangles`); their union is exactly the blocked area.

        Rectangles that touch only at a corner leave that corner passable for segment tests, while the
        benchmark convention forbids passing between two diagonally touching blocked cells. With
        `seal_diagonal_pinches`, a tiny diamond (half-diagonal 1e-6 cell) is added at each such corner
        so that any segment through it intersects an obstacle.
        """
        blocked = self.blocked(unknown_is_blocked=unknown_is_blocked)
        polys = rectangles_to_polygons(
            decompose_rectangles(blocked), self.resolution_m, self.origin_x_m, self.origin_y_m
        )
        if seal_diagonal_pinches:
            eps = max(_PINCH_SEAL_FRACTION * self.resolution_m, 100 * TOL_M)  # survives the tol_m shrink
            diamond = np.array([[eps, 0.0], [0.0, eps], [-eps, 0.0], [0.0, -eps]])
            for col, row in diagonal_pinch_corners(blocked):
                corner = np.array(
                    [self.origin_x_m + col * self.resolution_m, self.origin_y_m + row * self.resolution_m]
                )
                polys.append(ConvexPolygon(corner + diamond))
        return polys
