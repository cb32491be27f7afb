"""The project's scenario files: a map, the robots' starts and goals, stations and hidden obstacles (TOML).

Layout (lengths in metres, angles in radians, map frame of the grid convention in
docs/design.md, "Grid geometry"):

    name = "warehouse-small"
    description = "optional text"
    [map]
    file = "warehouse-small.map"   # relative to this file: a Moving AI .map or a ROS .yaml, or instead
    # rows = ["@@@@", "@..@", "@@@@"]  # Moving AI characters, row 0 first (y grows with the row)
    resolution_m = 0.5             # cell size for rows and .map files (default 1.0)
    [[robots]]
    id = "r1"
    start = [1.25, 2.0, 0.0]       # x, y, heading_rad
    goal = [30.0, 10.0]            # optional
    radius_m = 0.25                # optional
    [[stations]]
    name = "dock-1"
    position = [2.0, 3.0]
    [[hidden_obstacles]]           # in the world but not on the map: robots discover them
    kind = "circle"                # or "polygon" with vertices = [[x, y], ...], or "box" with min, max
    center = [10.0, 5.0]
    radius_m = 0.4
    [[lanes]]                      # one-way: routes cross the box along direction only (shared.maps.lanes)
    name = "door-east"
    min = [29.0, 19.0]
    max = [31.0, 20.0]
    direction = [1.0, 0.0]
    [[parking]]                    # a row of parking spots: robots wait here when no station is free
    name = "park-south"            # spots park-south-1 .. park-south-<count>
    first = [2.0, 1.25]
    last = [28.0, 1.25]            # optional when count = 1
    count = 22                     # evenly spaced, at least PARKING_SPACING_M apart

Decoding is strict (msgspec, forbid_unknown_fields): a typo is an error, reported with its line.
"""

from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from shared.geometry import Circle, ConvexPolygon, Obstacle
from shared.maps.errors import MapFormatError
from shared.maps.grid import OccupancyGrid
from shared.maps.lanes import Lane
from shared.maps.movingai import load_movingai_map, occupancy_from_rows
from shared.maps.ros import load_ros_map
from shared.maps.tomlcheck import Checker, FieldPath, TomlLines, read_toml, schema_error

log = logging.getLogger(__name__)

ROBOT_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
"""Valid robot ids: 1-64 characters of [A-Za-z0-9_-], starting with a letter or digit (they go into
Zenoh key expressions)."""

DEFAULT_ROBOT_RADIUS_M = 0.25
PARKING_SPACING_M = 2 * DEFAULT_ROBOT_RADIUS_M + 0.3
"""The least distance between two parking spots: two robots of the default radius parked side by side
keep the default safety gap (0.3 m) between their discs."""


class _Spec(msgspec.Struct, forbid_unknown_fields=True):
    """Base of the strict TOML schema structs."""


class _MapSpec(_Spec):
    file: str | None = None
    rows: list[str] | None = None
    resolution_m: float | None = None


class _RobotSpec(_Spec):
    id: str
    start: tuple[float, float, float]
    goal: tuple[float, float] | None = None
    radius_m: float = DEFAULT_ROBOT_RADIUS_M


class _StationSpec(_Spec):
    name: str
    position: tuple[float, float]


class _CircleSpec(_Spec, tag="circle", tag_field="kind"):
    center: tuple[float, float]
    radius_m: float


class _PolygonSpec(_Spec, tag="polygon", tag_field="kind"):
    vertices: list[tuple[float, float]]


class _BoxSpec(_Spec, tag="box", tag_field="kind"):
    min: tuple[float, float]
    max: tuple[float, float]


class _LaneSpec(_Spec):
    name: str
    min: tuple[float, float]
    max: tuple[float, float]
    direction: tuple[float, float]


class _ParkingSpec(_Spec):
    name: str
    first: tuple[float, float]
    count: int = 1
    last: tuple[float, float] | None = None


class _ScenarioSpec(_Spec):
    name: str
    map: _MapSpec
    description: str = ""
    robots: list[_RobotSpec] = []
    stations: list[_StationSpec] = []
    hidden_obstacles: list[_CircleSpec | _PolygonSpec | _BoxSpec] = []
    lanes: list[_LaneSpec] = []
    parking: list[_ParkingSpec] = []


@dataclass(frozen=True)
class ScenarioRobot:
    """A robot of a scenario: start (x_m, y_m, heading_rad), optional goal (x_m, y_m), body radius."""

    robot_id: str
    start: tuple[float, float, float]
    goal: tuple[float, float] | None = None
    radius_m: float = DEFAULT_ROBOT_RADIUS_M


@dataclass(frozen=True)
class Station:
    """A named pick-up / drop-off point at `position` (x_m, y_m)."""

    name: str
    position: tuple[float, float]


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario; `hidden_obstacles` exist in the world but not on `grid`."""

    name: str
    grid: OccupancyGrid
    robots: tuple[ScenarioRobot, ...]
    stations: tuple[Station, ...]
    hidden_obstacles: tuple[Obstacle, ...]
    path: Path
    description: str = ""
    lanes: tuple[Lane, ...] = ()  # one-way lanes: traffic rules for the edge's routes (shared.maps.lanes)
    parking: tuple[Station, ...] = ()  # where robots wait for a free station (edge_server.tasks)

    def robot(self, robot_id: str) -> ScenarioRobot:
        """The robot with this id (KeyError if none)."""
        for r in self.robots:
            if r.robot_id == robot_id:
                return r
        raise KeyError(robot_id)

    def station(self, name: str) -> Station:
        """The station with this name (KeyError if none)."""
        for s in self.stations:
            if s.name == name:
                return s
        raise KeyError(name)


def _load_grid(checker: Checker, spec: _MapSpec, name: str) -> OccupancyGrid:
    if (spec.file is None) == (spec.rows is None):
        raise checker.fail(("map",), "give exactly one of 'file' and 'rows'")
    resolution = spec.resolution_m
    if resolution is not None and not (math.isfinite(resolution) and resolution > 0):
        raise checker.fail(("map", "resolution_m"), f"must be a positive number, got {resolution}")
    if spec.rows is not None:
        lines = [checker.index.line_of(("map", "rows", k)) for k in range(len(spec.rows))]
        occ = occupancy_from_rows(spec.rows, path=checker.path, lines=lines)
        return OccupancyGrid(occ, resolution_m=resolution or 1.0, name=name)
    assert spec.file is not None
    file = Path(spec.file)
    if not file.is_absolute():
        file = checker.path.parent / file
    if not file.is_file():
        raise checker.fail(("map", "file"), f"map file not found: {file}")
    suffix = file.suffix.lower()
    if suffix == ".map":
        grid = load_movingai_map(file)
        return OccupancyGrid(grid.occupancy, resolution_m=resolution or 1.0, name=grid.name)
    if suffix in (".yaml", ".yml"):
        if resolution is not None:
            raise checker.fail(("map", "resolution_m"), "a ROS map sets its own resolution; remove this key")
        return load_ros_map(file)
    raise checker.fail(("map", "file"), f"unsupported map file type {suffix!r} (use .map, .yaml or .yml)")


def _obstacle(checker: Checker, k: int, spec: _CircleSpec | _PolygonSpec | _BoxSpec) -> Obstacle:
    field: FieldPath = ("hidden_obstacles", k)
    try:
        match spec:
            case _CircleSpec(center=center, radius_m=radius):
                checker.finite((*field, "center"), (*center, radius))
                return Circle(center[0], center[1], radius)
            case _PolygonSpec(vertices=vertices):
                checker.finite((*field, "vertices"), tuple(v for xy in vertices for v in xy))
                return ConvexPolygon(np.array(vertices, dtype=np.float64).reshape(-1, 2))
            case _BoxSpec(min=lo, max=hi):
                checker.finite((*field, "min"), (*lo, *hi))
                if not (hi[0] > lo[0] and hi[1] > lo[1]):
                    raise checker.fail(
                        (*field, "max"), f"max {list(hi)} must exceed min {list(lo)} in x and y"
                    )
                return ConvexPolygon.rectangle(lo[0], lo[1], hi[0], hi[1])
    except ValueError as exc:
        if isinstance(exc, MapFormatError):
            raise
        raise checker.fail(field, str(exc)) from exc
    raise AssertionError(f"unhandled obstacle spec {spec!r}")


def _lanes(checker: Checker, specs: list[_LaneSpec]) -> tuple[Lane, ...]:
    lanes: list[Lane] = []
    for k, spec in enumerate(specs):
        if any(lane.name == spec.name for lane in lanes):
            raise checker.fail(("lanes", k, "name"), f"duplicate lane name {spec.name!r}")
        try:
            lanes.append(Lane(spec.name, (*spec.min, *spec.max), spec.direction))
        except ValueError as exc:
            raise checker.fail(("lanes", k), str(exc)) from exc
    return tuple(lanes)


def _check_point(
    checker: Checker,
    field: FieldPath,
    what: str,
    xy: tuple[float, float],
    grid: OccupancyGrid,
    hidden: tuple[Obstacle, ...],
) -> None:
    checker.finite(field, xy)
    cell = grid.world_to_cell([xy])
    if not grid.in_bounds(cell)[0]:
        w, h = grid.size_m
        raise checker.fail(
            field,
            f"{what} ({xy[0]}, {xy[1]}) lies outside the map "
            f"[{grid.origin_x_m}, {grid.origin_x_m + w}] x [{grid.origin_y_m}, {grid.origin_y_m + h}]",
        )
    if not grid.is_free_point([xy])[0]:
        col, row = (int(v) for v in cell[0])
        raise checker.fail(
            field, f"{what} ({xy[0]}, {xy[1]}) lies in the blocked cell (col {col}, row {row})"
        )
    for k, ob in enumerate(hidden):
        if ob.contains([xy])[0]:
            raise checker.fail(field, f"{what} ({xy[0]}, {xy[1]}) lies inside hidden obstacle {k}")


def _robots(
    checker: Checker, specs: list[_RobotSpec], grid: OccupancyGrid, hidden: tuple[Obstacle, ...]
) -> list[ScenarioRobot]:
    """The scenario's robots, checked: valid unique ids, positive radii, free starts and goals."""
    robots: list[ScenarioRobot] = []
    seen: dict[str, int] = {}
    for k, r in enumerate(specs):
        field: FieldPath = ("robots", k)
        if not ROBOT_ID_PATTERN.fullmatch(r.id):
            raise checker.fail(
                (*field, "id"), f"invalid robot id {r.id!r}: use 1-64 of [A-Za-z0-9_-], starting alphanumeric"
            )
        if r.id in seen:
            raise checker.fail((*field, "id"), f"duplicate robot id {r.id!r} (also robots[{seen[r.id]}])")
        seen[r.id] = k
        if not (math.isfinite(r.radius_m) and r.radius_m > 0):
            raise checker.fail((*field, "radius_m"), f"must be a positive number, got {r.radius_m}")
        checker.finite((*field, "start"), r.start)
        _check_point(checker, (*field, "start"), "start", r.start[:2], grid, hidden)
        if r.goal is not None:
            _check_point(checker, (*field, "goal"), "goal", r.goal, grid, hidden)
        robots.append(ScenarioRobot(r.id, r.start, r.goal, r.radius_m))
    return robots


def _stations(
    checker: Checker, specs: list[_StationSpec], grid: OccupancyGrid, hidden: tuple[Obstacle, ...]
) -> list[Station]:
    """The scenario's stations, checked: unique non-empty names at free positions."""
    stations: list[Station] = []
    names: dict[str, int] = {}
    for k, s in enumerate(specs):
        if not s.name.strip():
            raise checker.fail(("stations", k, "name"), "must not be empty")
        if s.name in names:
            raise checker.fail(
                ("stations", k, "name"), f"duplicate station name {s.name!r} (also stations[{names[s.name]}])"
            )
        names[s.name] = k
        _check_point(checker, ("stations", k, "position"), "station", s.position, grid, hidden)
        stations.append(Station(s.name, s.position))
    return stations


def _parking(
    checker: Checker,
    specs: list[_ParkingSpec],
    grid: OccupancyGrid,
    hidden: tuple[Obstacle, ...],
    stations: list[Station],
) -> list[Station]:
    """The scenario's parking spots, checked: rows of unique names, every spot free and at least
    PARKING_SPACING_M from every other spot and station."""
    spots: list[Station] = []
    names = {s.name for s in stations}
    for k, spec in enumerate(specs):
        field: FieldPath = ("parking", k)
        if not spec.name.strip():
            raise checker.fail((*field, "name"), "must not be empty")
        if spec.count < 1:
            raise checker.fail((*field, "count"), f"must be at least 1, got {spec.count}")
        if spec.last is None and spec.count > 1:
            raise checker.fail((*field, "count"), f"a row of {spec.count} spots needs 'last'")
        checker.finite((*field, "first"), spec.first)
        last = spec.first if spec.last is None else spec.last
        checker.finite((*field, "last"), last)
        for i in range(spec.count):
            t = i / (spec.count - 1) if spec.count > 1 else 0.0
            xy = (
                spec.first[0] + t * (last[0] - spec.first[0]),
                spec.first[1] + t * (last[1] - spec.first[1]),
            )
            name = f"{spec.name}-{i + 1}"
            if name in names:
                raise checker.fail((*field, "name"), f"parking spot {name!r} repeats a station or spot name")
            _check_point(checker, (*field, "first"), f"parking spot {name}", xy, grid, hidden)
            for other in (*stations, *spots):
                d = math.dist(xy, other.position)
                if d < PARKING_SPACING_M:
                    raise checker.fail(
                        field,
                        f"parking spot {name} at ({xy[0]:.2f}, {xy[1]:.2f}) is {d:.2f} m from {other.name}; "
                        f"keep spots {PARKING_SPACING_M:.1f} m from every spot and station",
                    )
            names.add(name)
            spots.append(Station(name, xy))
    return spots


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Load and check a scenario TOML file (layout in the module docstring).

    Raises MapFormatError with the line for TOML syntax errors, schema errors (unknown or missing
    field, wrong type: the message names the field path) and semantic errors: an invalid or duplicate
    robot id, a duplicate station name, a start, goal, station or parking spot outside the map, in a
    blocked cell or inside a hidden obstacle, a non-positive radius, an invalid hidden obstacle, parking
    spots too close together, a bad map.
    """
    p = Path(path)
    text, data = read_toml(p)
    checker = Checker(p, TomlLines(text))
    try:
        spec = msgspec.convert(data, type=_ScenarioSpec)
    except msgspec.ValidationError as exc:
        raise schema_error(checker, exc) from exc
    if not spec.name.strip():
        raise checker.fail(("name",), "must not be empty")
    grid = _load_grid(checker, spec.map, spec.name)
    hidden = tuple(_obstacle(checker, k, h) for k, h in enumerate(spec.hidden_obstacles))

    robots = _robots(checker, spec.robots, grid, hidden)
    stations = _stations(checker, spec.stations, grid, hidden)
    log.debug("loaded scenario %s: %d robots, %d stations", p, len(robots), len(stations))
    return Scenario(
        name=spec.name,
        grid=grid,
        robots=tuple(robots),
        stations=tuple(stations),
        hidden_obstacles=hidden,
        path=p,
        description=spec.description,
        lanes=_lanes(checker, spec.lanes),
        parking=tuple(_parking(checker, spec.parking, grid, hidden, stations)),
    )
