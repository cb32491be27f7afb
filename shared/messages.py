"""Wire schemas of every message edgefleet sends, as tagged msgspec Structs.

Schema evolution rules: a new field gets a default and is appended at the end; a field never changes
type or position; the `type` tag names the message. Times are integer nanoseconds, lengths metres,
angles radians. Encoded as MessagePack maps with field names, so a plain-msgpack peer reads a dict.
Decoding is strict, unknown fields included: a peer of an older release rejects a message carrying a
field appended later (counted as a `schema` reject), so upgrade the edge before the robots.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from shared.bounds import (
    FLOAT_MAX,
    MAX_FLEET_ROBOTS,
    MAX_MAP_CELLS,
    MAX_SCAN_BEAMS,
    MAX_SIGHTING_POINTS,
    MAX_WAYPOINTS,
    BoundsError,
    Coord,
    Finite,
    FreeText,
    IdText,
    NoneOrNonNegInt,
    NonNegFinite,
    NonNegInt,
    Point,
    in_force,
)
from shared.clock import MAX_CLOCK_OFFSET_NS

SCHEMA_VERSION = 1

RobotMode = Literal["idle", "tracking", "recovering", "avoiding", "approaching", "holding", "arrived"]

NAME_PATTERN = "^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"
"""A robot id (shared.keys validates the same names)."""
RobotId = Annotated[str, Meta(max_length=64, pattern=NAME_PATTERN)]
Version = Annotated[int, Meta(ge=SCHEMA_VERSION, le=SCHEMA_VERSION)]
"""The schema versions this code speaks (the codec reports another as "bad_version")."""
Points = Annotated[list[Point], Meta(max_length=MAX_SIGHTING_POINTS)]
ClockOffset = Annotated[int, Meta(ge=-MAX_CLOCK_OFFSET_NS, le=MAX_CLOCK_OFFSET_NS)]
Occupancy = Annotated[int, Meta(ge=-1, le=100)]  # ROS: -1 unknown, 0 free .. 100 occupied
Radius = Annotated[float, Meta(gt=0.0, le=100.0)]  # a robot (m)
# int8 occupancy as unsigned bytes: 0..100 and 0xFF (-1)
_VALID_GRID_BYTES = bytes([*range(101), 0xFF])


class _Message(msgspec.Struct, tag_field="type", forbid_unknown_fields=True, frozen=True):
    """Base of all messages (the tag field `type` is added by msgspec)."""


class Pose(_Message, tag="pose", frozen=True):
    """A robot's pose in the map frame and its measured velocity."""

    robot_id: RobotId
    seq: NonNegInt
    stamp_ns: NonNegInt
    x_m: Coord
    y_m: Coord
    heading_rad: Finite
    speed_mps: Finite = 0.0
    yaw_rate_radps: Finite = 0.0
    version: Version = SCHEMA_VERSION
    run_ns: NonNegInt = 0  # when the robot process began (wall ns): `seq` counts within one run (0: unknown)

    def __post_init__(self) -> None:
        bounds = in_force()
        bounds.check_point(self.x_m, self.y_m, "x_m")
        bounds.check_stamp(self.stamp_ns)


class Sightings(_Message, tag="sightings", frozen=True):
    """Range-sensor evidence from one scan, in the map frame.

    The segment from the sensor origin to each hit point, and to each free end point, is free space;
    each hit point is an obstacle surface point. `free_ends` are beams that found nothing within range.
    """

    robot_id: RobotId
    seq: NonNegInt
    stamp_ns: NonNegInt
    origin_x_m: Coord
    origin_y_m: Coord
    hits: Points = []
    free_ends: Points = []
    version: Version = SCHEMA_VERSION
    run_ns: NonNegInt = 0  # when the robot process's evidence began (wall ns): `seq` counts within one run
    # (an id: runs are told apart by it, never ordered; 0: unknown)

    def __post_init__(self) -> None:
        bounds = in_force()
        bounds.check_point(self.origin_x_m, self.origin_y_m, "origin_x_m")
        bounds.check_points(self.hits, "hits")
        bounds.check_points(self.free_ends, "free_ends")
        bounds.check_stamp(self.stamp_ns)


class Status(_Message, tag="status", frozen=True):
    """What the robot is doing: its mode, which route it follows and how far along it is."""

    robot_id: RobotId
    seq: NonNegInt
    stamp_ns: NonNegInt
    mode: RobotMode
    route_seq: NoneOrNonNegInt = -1
    waypoint_index: NonNegInt = 0
    progress_m: NonNegFinite = 0.0
    goal_id: IdText = ""
    error: FreeText = ""
    version: Version = SCHEMA_VERSION
    # Ground-truth counters of the simulated robot (the demo's summary reads them); appended fields.
    goals_reached: NonNegInt = 0
    distance_m: NonNegFinite = 0.0
    collisions_obstacle: NonNegInt = 0  # entries into contact with a map or hidden obstacle
    max_lateral_dev_m: NonNegFinite = 0.0  # largest deviation from an accepted route while tracking it
    route_latency_ns: NoneOrNonNegInt = -1  # last accepted route: its cause's stamp to its receipt here
    routes_rejected: NonNegInt = 0  # stale, out-of-order or implausible routes dropped
    payloads_rejected: NonNegInt = 0  # received payloads that failed strict decoding, all keys together
    # Clock sync with the edge (shared.clock): edge clock − robot clock, and the round trip of the ping
    # it came from (-1: no estimate yet, offset 0 assumed)
    clock_offset_ns: ClockOffset = 0
    clock_rtt_ns: NoneOrNonNegInt = -1
    route_age_ns: NoneOrNonNegInt = -1  # last accepted route: its stamp to its receipt, on the edge's clock
    run_ns: NonNegInt = 0  # when the robot process began (wall ns): `seq` counts within one run (0: unknown)
    route_latency_seq: NoneOrNonNegInt = -1  # the route `route_latency_ns` is of (-1: none, or not said)

    def __post_init__(self) -> None:
        # a status brings its own clock estimate: its stamp is checked with it where the robot has one
        in_force().check_stamp(
            self.stamp_ns, offset_ns=self.clock_offset_ns if self.clock_rtt_ns >= 0 else None
        )


class Goal(_Message, tag="goal", frozen=True):
    """A navigation goal for one robot, from a client or the task generator."""

    robot_id: RobotId
    goal_id: IdText
    stamp_ns: NonNegInt
    x_m: Coord
    y_m: Coord
    heading_rad: Finite | None = None
    version: Version = SCHEMA_VERSION

    def __post_init__(self) -> None:
        bounds = in_force()
        bounds.check_point(self.x_m, self.y_m, "x_m")
        bounds.check_stamp(self.stamp_ns)


class Route(_Message, tag="route", frozen=True):
    """A planned route for one robot: a lease on its first `released` waypoints for `lease_s` seconds.

    Robots accept a route only if (term, seq) is newer than the last one they accepted.
    """

    robot_id: RobotId
    seq: NonNegInt
    stamp_ns: NonNegInt
    map_version: NonNegInt
    waypoints: Annotated[list[Point], Meta(max_length=MAX_WAYPOINTS)]
    released: NonNegInt
    lease_s: NonNegFinite
    goal_id: IdText = ""
    term: NonNegInt = 0
    version: Version = SCHEMA_VERSION
    cause_stamp_ns: NonNegInt = 0  # stamp of the sighting, goal or pose that caused this plan (0: none)

    def __post_init__(self) -> None:
        if self.released > len(self.waypoints):
            raise BoundsError(
                "out_of_range",
                f"released must be within [0, {len(self.waypoints)}] (the number of waypoints), "
                f"got {self.released}",
                "released",
            )
        bounds = in_force()
        bounds.check_lease(self.lease_s)
        bounds.check_points(self.waypoints, "waypoints")
        bounds.check_stamp(self.stamp_ns)


class MapUpdate(_Message, tag="map_update", frozen=True):
    """A version of the fused occupancy grid: the full grid (`full`) or the cells changed since a base.

    A delta holds the cells changed since `base_version`: `cells` holds flat row-major indices and
    `values` the occupancy in [0, 100] (-1 unknown), as in ROS.
    A full update carries every cell in `grid` (int8 bytes, row-major, row 0 at origin_y_m).
    """

    map_version: NonNegInt
    stamp_ns: NonNegInt
    origin_x_m: Coord
    origin_y_m: Coord
    resolution_m: Annotated[float, Meta(gt=0.0, le=1e3)]
    width: Annotated[int, Meta(ge=1, le=MAX_MAP_CELLS)]
    height: Annotated[int, Meta(ge=1, le=MAX_MAP_CELLS)]
    full: bool
    base_version: NonNegInt = 0
    grid: Annotated[bytes, Meta(max_length=MAX_MAP_CELLS)] = b""
    cells: Annotated[list[Annotated[int, Meta(ge=0, le=MAX_MAP_CELLS)]], Meta(max_length=MAX_MAP_CELLS)] = []
    values: Annotated[list[Occupancy], Meta(max_length=MAX_MAP_CELLS)] = []
    version: Version = SCHEMA_VERSION

    def __post_init__(self) -> None:
        n_cells = self.width * self.height
        if n_cells > MAX_MAP_CELLS:
            raise BoundsError(
                "too_long", f"map of {self.width}x{self.height} cells exceeds {MAX_MAP_CELLS} cells", "width"
            )
        if self.full:
            self._check_full(n_cells)
        else:
            self._check_delta(n_cells)
        in_force().check_stamp(self.stamp_ns)

    def _check_full(self, n_cells: int) -> None:
        if len(self.grid) != n_cells:
            raise BoundsError(
                "schema",
                f"a full map of {self.width}x{self.height} needs {n_cells} grid bytes, got {len(self.grid)}",
                "grid",
            )
        if self.cells or self.values:
            raise BoundsError("schema", "a full map carries its cells in grid, not in cells/values", "cells")
        if self.grid.translate(None, _VALID_GRID_BYTES):  # bytes left over: some cell is out of range
            index, byte = next((i, b) for i, b in enumerate(self.grid) if b not in _VALID_GRID_BYTES)
            value = byte - 256 if byte > 127 else byte  # as int8
            raise BoundsError(
                "out_of_range", f"occupancy must be -1 or in [0, 100], got {value}", f"grid[{index}]"
            )

    def _check_delta(self, n_cells: int) -> None:
        if self.grid:
            raise BoundsError("schema", "a delta map update carries cells/values, not grid", "grid")
        if len(self.values) != len(self.cells):
            raise BoundsError(
                "schema",
                f"{len(self.cells)} cells but {len(self.values)} values: they must pair up",
                "values",
            )
        if self.cells and max(self.cells) >= n_cells:
            index, value = next((i, c) for i, c in enumerate(self.cells) if c >= n_cells)
            raise BoundsError(
                "out_of_range", f"cells must be within [0, {n_cells - 1}], got {value}", f"cells[{index}]"
            )


class Scan(_Message, tag="scan", frozen=True):
    """One raw range scan and the pose it was taken at (central control mode: robot → edge, every tick).

    Beam k points at `angle_min_rad + k·angle_step_rad` from the heading; a beam that hit nothing
    reports `max_range_m` exactly.
    """

    robot_id: RobotId
    seq: NonNegInt
    stamp_ns: NonNegInt
    x_m: Coord
    y_m: Coord
    heading_rad: Finite
    ranges_m: Annotated[list[NonNegFinite], Meta(max_length=MAX_SCAN_BEAMS)]
    angle_min_rad: Finite
    angle_step_rad: Finite
    max_range_m: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)]
    version: Version = SCHEMA_VERSION

    def __post_init__(self) -> None:
        bounds = in_force()
        bounds.check_point(self.x_m, self.y_m, "x_m")
        bounds.check_stamp(self.stamp_ns)


class WheelCommand(_Message, tag="wheel_command", frozen=True):
    """The twist a robot in central control mode drives until the next one (edge → robot).

    for_seq: the `Scan.seq` it answers. mode: the robot mode the decision implies. (route_term,
    route_seq): the route the decision followed ((0, -1): none), so the robot reports a mode against
    the route it belongs to.
    """

    robot_id: RobotId
    seq: NonNegInt
    stamp_ns: NonNegInt
    v_mps: Finite
    w_radps: Finite
    for_seq: NonNegInt
    mode: RobotMode
    version: Version = SCHEMA_VERSION
    route_term: NonNegInt = 0
    route_seq: NoneOrNonNegInt = -1

    def __post_init__(self) -> None:
        in_force().check_stamp(self.stamp_ns)


FleetEntry = tuple[RobotId, Coord, Coord, Finite, Radius]


class FleetView(_Message, tag="fleet_view", frozen=True):
    """Where the fleet's robots are, as the edge's registry knows them (edge → robots, about 10 Hz).

    Robots whose access rules let them read no other robot's pose (docs/deployment.md) take the other
    robots' positions from here: each entry is (robot_id, x_m, y_m, heading_rad, radius_m) of a robot
    alive at the edge, in the map frame, as of its latest pose.
    """

    stamp_ns: NonNegInt
    robots: Annotated[list[FleetEntry], Meta(max_length=MAX_FLEET_ROBOTS)] = []
    version: Version = SCHEMA_VERSION

    def __post_init__(self) -> None:
        bounds = in_force()
        if bounds.area_m is not None:
            bounds.check_points([(e[1], e[2]) for e in self.robots], "robots")
        bounds.check_stamp(self.stamp_ns)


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
