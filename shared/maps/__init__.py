"""Occupancy grids and the loaders for every map and scenario format edgefleet reads."""

from shared.maps.errors import MapFormatError
from shared.maps.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from shared.maps.lanes import Lane
from shared.maps.loader import MAP_SUFFIXES, load_map
from shared.maps.movingai import (
    BLOCKED_CHARS,
    FREE_CHARS,
    ScenProblem,
    load_movingai_map,
    load_movingai_scen,
    occupancy_from_rows,
)
from shared.maps.ros import load_ros_map, occupancy_from_pixels, read_pgm
from shared.maps.scenario import (
    ROBOT_ID_PATTERN,
    Scenario,
    ScenarioRobot,
    Station,
    load_scenario,
)

__all__ = [
    "BLOCKED_CHARS",
    "FREE",
    "FREE_CHARS",
    "MAP_SUFFIXES",
    "OCCUPIED",
    "ROBOT_ID_PATTERN",
    "UNKNOWN",
    "Lane",
    "MapFormatError",
    "OccupancyGrid",
    "ScenProblem",
    "Scenario",
    "ScenarioRobot",
    "Station",
    "load_map",
    "load_movingai_map",
    "load_movingai_scen",
    "load_ros_map",
    "load_scenario",
    "occupancy_from_pixels",
    "occupancy_from_rows",
    "read_pgm",
]
