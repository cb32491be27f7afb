"""One-way lanes: a scenario's traffic rules for the edge's routes.

A lane is a box of the floor that routes may cross in one direction only, as the painted one-way lanes of a
warehouse's doors and narrow aisles. Two lanes side by side, opposite ways, split a door so that robots
meet there on their own side instead of nose to nose in the middle.

The rule each planner follows (edge_server.planning.lanes): a lane is closed to a route whose goal lies
against the lane's direction from its start (`(goal - start) · direction < 0`), and for that route the
lane is an obstacle. A lane is never closed to a route that starts or ends in it (within
`LANE_ENTRY_MARGIN_M` plus the robot's radius): a robot that stands in a lane may leave it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.geometry import ConvexPolygon

LANE_ENTRY_MARGIN_M = 0.25  # a start or goal this close to a lane (beyond the radius) counts as in it


@dataclass(frozen=True)
class Lane:
    """A one-way box [x0, y0, x1, y1] (m, map frame) that routes cross along `direction` (a unit vector)."""

    name: str
    box: tuple[float, float, float, float]
    direction: tuple[float, float]

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = self.box
        if not all(math.isfinite(v) for v in (*self.box, *self.direction)):
            raise ValueError(f"lane {self.name!r}: box and direction must be finite numbers")
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"lane {self.name!r}: max [{x1}, {y1}] must exceed min [{x0}, {y0}] in x and y")
        norm = math.hypot(*self.direction)
        if norm < 1e-9:
            raise ValueError(f"lane {self.name!r}: direction must not be zero")
        object.__setattr__(self, "direction", (self.direction[0] / norm, self.direction[1] / norm))

    def distance_m(self, x_m: float, y_m: float) -> float:
        """How far (x_m, y_m) lies outside the box (0 inside it)."""
        x0, y0, x1, y1 = self.box
        dx = max(x0 - x_m, 0.0, x_m - x1)
        dy = max(y0 - y_m, 0.0, y_m - y1)
        return math.hypot(dx, dy)

    def closed_to(self, start: tuple[float, float], goal: tuple[float, float], radius_m: float) -> bool:
        """Whether a route from `start` to `goal` of a robot of `radius_m` must keep out of the lane."""
        ux, uy = self.direction
        if (goal[0] - start[0]) * ux + (goal[1] - start[1]) * uy >= 0.0:
            return False
        reach = radius_m + LANE_ENTRY_MARGIN_M
        return self.distance_m(*start) > reach and self.distance_m(*goal) > reach

    def obstacle(self) -> ConvexPolygon:
        """The lane as an obstacle, for a route it is closed to."""
        return ConvexPolygon.rectangle(*self.box)


def closed_lanes(
    lanes: tuple[Lane, ...], start: tuple[float, float], goal: tuple[float, float], radius_m: float
) -> tuple[int, ...]:
    """The indices of the lanes closed to the route from `start` to `goal` (`Lane.closed_to`)."""
    return tuple(k for k, lane in enumerate(lanes) if lane.closed_to(start, goal, radius_m))


__all__ = ["LANE_ENTRY_MARGIN_M", "Lane", "closed_lanes"]
