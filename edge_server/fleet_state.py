"""What the edge holds about its fleet, in one data-only object the loop's parts share: the robots'
plans and registry, the term and the role, the other edges seen alive and the robots' clock offsets.

No part holds the server: each is given this state and the few collaborators it needs. Only the loop
thread reads or writes it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from edge_server.registry import FleetRegistry
from edge_server.routes import RobotPlan
from shared.maps.scenario import ScenarioRobot


@dataclass
class FleetState:
    """The fleet as this edge knows it (the module docstring)."""

    registry: FleetRegistry
    term: int
    """This edge's term: routes carry it, and robots take only newer (term, seq)."""
    active: bool
    """The role: serving (active) or following the active edge (standby)."""
    plans: dict[str, RobotPlan] = field(default_factory=dict)
    edges_alive: set[str] = field(default_factory=set)
    """Other edges' ids whose alive/edge token is up."""
    peer_term: int = 0
    """The highest term seen in another edge's routes."""
    clock_offsets: dict[str, tuple[int, int]] = field(default_factory=dict)
    """robot id -> (edge clock − robot clock, ping round trip) as the robot last reported (ns)."""

    def offset_ns(self, robot_id: str) -> int:
        """The robot's clock offset as it last reported it (0 before it has)."""
        return self.clock_offsets.get(robot_id, (0, -1))[0]


@dataclass(frozen=True)
class Radii:
    """The robots' radii: the scenario's, else `default_m` (the largest of the scenario's, or the
    configured one), which is also the radius routes are planned for."""

    default_m: float
    by_robot: Mapping[str, float]

    @classmethod
    def of(cls, robots: Iterable[ScenarioRobot], configured_m: float | None) -> Radii:
        robots = list(robots)
        default_m = configured_m or max((r.radius_m for r in robots), default=0.25)
        return cls(default_m, {r.robot_id: r.radius_m for r in robots})

    def __call__(self, robot_id: str) -> float:
        return self.by_robot.get(robot_id, self.default_m)


__all__ = ["FleetState", "Radii"]
