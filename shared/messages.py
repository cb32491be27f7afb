"""Wire schemas of every message edgefleet sends, as tagged msgspec Structs.

Schema evolution rules: a new field gets a default and is appended at the end; a field never changes
type or position; the `type` tag names the message. Times are integer nanoseconds, lengths metres,
angles radians. Encoded as MessagePack maps with field names, so a plain-msgpack peer reads a dict.
Decoding is strict, unknown fields included: a peer of an older release rejects a message carrying a
field appended later (counted as a `schema` reject), so upgrade the edge before the robots.
"""

from __future__ import annotations

from typing import Literal

import msgspec

SCHEMA_VERSION = 1

RobotMode = Literal["idle", "tracking", "recovering", "avoiding", "approaching", "holding", "arrived"]


class _Message(msgspec.Struct, tag_field="type", forbid_unknown_fields=True, frozen=True):
    """Base of all messages (the tag field `type` is added by msgspec)."""


class Pose(_Message, tag="pose", frozen=True):
    """A robot's pose in the map frame and its measured velocity."""

    robot_id: str
    seq: int
    stamp_ns: int
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    version: int = SCHEMA_VERSION


class Sightings(_Message, tag="sightings", frozen=True):
    """Range-sensor evidence from one scan, in the map frame.

    The segment from the sensor origin to each hit point, and to each free end point, is free space;
    each hit point is an obstacle surface point. `free_ends` are beams that found nothing within range.
    """

    robot_id: str
    seq: int
    stamp_ns: int
    origin_x_m: float
    origin_y_m: float
    hits: list[tuple[float, float]] = []
    free_ends: list[tuple[float, float]] = []
    version: int = SCHEMA_VERSION
    run_ns: int = 0  # when the robot process's evidence began (wall ns): `seq` counts within one run
    # (an id: runs are told apart by it, never ordered; 0: unknown)


class Status(_Message, tag="status", frozen=True):
    """What the robot is doing: its mode, which route it follows and how far along it is."""

    robot_id: str
    seq: int
    stamp_ns: int
    mode: RobotMode
    route_seq: int = -1
    waypoint_index: int = 0
    progress_m: float = 0.0
    goal_id: str = ""
    error: str = ""
    version: int = SCHEMA_VERSION
    # Ground-truth counters of the simulated robot (the demo's summary reads them); appended fields.
    goals_reached: int = 0
    distance_m: float = 0.0
    collisions_obstacle: int = 0  # entries into contact with a map or hidden obstacle
    max_lateral_dev_m: float = 0.0  # largest deviation from an accepted route while tracking it
    route_latency_ns: int = -1  # last accepted route: its cause's stamp to its receipt here (-1: none)
    routes_rejected: int = 0  # stale or out-of-order routes dropped
    payloads_rejected: int = 0  # received payloads that failed strict decoding, all keys together
    # Clock sync with the edge (shared.clock): edge clock − robot clock, and the round trip of the ping
    # it came from (-1: no estimate yet, offset 0 assumed)
    clock_offset_ns: int = 0
    clock_rtt_ns: int = -1
    route_age_ns: int = -1  # last accepted route: its stamp to its receipt, on the edge's clock (-1: none)


class Goal(_Message, tag="goal", frozen=True):
    """A navigation goal for one robot, from a client or the task generator."""

    robot_id: str
    goal_id: str
    stamp_ns: int
    x_m: float
    y_m: float
    heading_rad: float | None = None
    version: int = SCHEMA_VERSION


class Route(_Message, tag="route", frozen=True):
    """A planned route for one robot: a lease on its first `released` waypoints for `lease_s` seconds.

    Robots accept a route only if (term, seq) is newer than the last one they accepted.
    """

    robot_id: str
    seq: int
    stamp_ns: int
    map_version: int
    waypoints: list[tuple[float, float]]
    released: int
    lease_s: float
    goal_id: str = ""
    term: int = 0
    version: int = SCHEMA_VERSION
    cause_stamp_ns: int = 0  # stamp of the sighting, goal or pose that caused this plan (0: none)


class MapUpdate(_Message, tag="map_update", frozen=True):
    """A version of the fused occupancy grid: the full grid (`full`) or the cells changed since a base.

    A delta holds the cells changed since `base_version`: `cells` holds flat row-major indices and
    `values` the occupancy in [0, 100] (-1 unknown), as in ROS.
    A full update carries every cell in `grid` (int8 bytes, row-major, row 0 at origin_y_m).
    """

    map_version: int
    stamp_ns: int
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    width: int
    height: int
    full: bool
    base_version: int = 0
    grid: bytes = b""
    cells: list[int] = []
    values: list[int] = []
    version: int = SCHEMA_VERSION


class Scan(_Message, tag="scan", frozen=True):
    """One raw range scan and the pose it was taken at (central control mode: robot → edge, every tick).

    Beam k points at `angle_min_rad + k·angle_step_rad` from the heading; a beam that hit nothing
    reports `max_range_m` exactly.
    """

    robot_id: str
    seq: int
    stamp_ns: int
    x_m: float
    y_m: float
    heading_rad: float
    ranges_m: list[float]
    angle_min_rad: float
    angle_step_rad: float
    max_range_m: float
    version: int = SCHEMA_VERSION


class WheelCommand(_Message, tag="wheel_command", frozen=True):
    """The twist a robot in central control mode drives until the next one (edge → robot).

    for_seq: the `Scan.seq` it answers. mode: the robot mode the decision implies. (route_term,
    route_seq): the route the decision followed ((0, -1): none), so the robot reports a mode against
    the route it belongs to.
    """

    robot_id: str
    seq: int
    stamp_ns: int
    v_mps: float
    w_radps: float
    for_seq: int
    mode: RobotMode
    version: int = SCHEMA_VERSION
    route_term: int = 0
    route_seq: int = -1


class FleetView(_Message, tag="fleet_view", frozen=True):
    """Where the fleet's robots are, as the edge's registry knows them (edge → robots, about 10 Hz).

    Robots whose access rules let them read no other robot's pose (docs/deployment.md) take the other
    robots' positions from here: each entry is (robot_id, x_m, y_m, heading_rad, radius_m) of a robot
    alive at the edge, in the map frame, as of its latest pose.
    """

    stamp_ns: int
    robots: list[tuple[str, float, float, float, float]] = []
    version: int = SCHEMA_VERSION


Message = Pose | Sightings | Status | Goal | Route | MapUpdate | Scan | WheelCommand | FleetView

__all__ = [
    "SCHEMA_VERSION",
    "FleetView",
    "Goal",
    "MapUpdate",
    "Message",
    "Pose",
    "RobotMode",
    "Route",
    "Scan",
    "Sightings",
    "Status",
    "WheelCommand",
]
