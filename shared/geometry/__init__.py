"""Obstacle geometry: convex shapes, batched collision queries and grid-to-rectangle decomposition."""

from shared.geometry.convex import DEFAULT_CORNER_STEP_RAD, TOL_M, Circle, ConvexPolygon, Obstacle
from shared.geometry.grid_decomp import (
    Rect,
    decompose_rectangles,
    diagonal_pinch_corners,
    rectangles_to_polygons,
)
from shared.geometry.raycast import discs_ray_cast
from shared.geometry.shapes import ObstacleSet, segment_hits_any, segments_hit_any

__all__ = [
    "DEFAULT_CORNER_STEP_RAD",
    "TOL_M",
    "Circle",
    "ConvexPolygon",
    "Obstacle",
    "ObstacleSet",
    "Rect",
    "decompose_rectangles",
    "diagonal_pinch_corners",
    "discs_ray_cast",
    "rectangles_to_polygons",
    "segment_hits_any",
    "segments_hit_any",
]
