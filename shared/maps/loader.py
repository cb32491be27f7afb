"""One entry point that loads any supported map file by its extension."""

from __future__ import annotations

import os
from pathlib import Path

from shared.maps.errors import MapFormatError
from shared.maps.grid import OccupancyGrid
from shared.maps.movingai import load_movingai_map
from shared.maps.ros import load_ros_map
from shared.maps.scenario import load_scenario

MAP_SUFFIXES = (".map", ".yaml", ".yml", ".toml")


def load_map(path: str | os.PathLike[str]) -> OccupancyGrid:
    """The occupancy grid of a Moving AI `.map`, a ROS map_server `.yaml`/`.yml`, or a scenario `.toml`
    (its map). Raises MapFormatError for a missing file, an unknown extension or a malformed file."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MAP_SUFFIXES:
        raise MapFormatError(
            p, f"unknown map file type {suffix or '(none)'!r}; expected one of {MAP_SUFFIXES}"
        )
    if not p.is_file():
        raise MapFormatError(p, "no such file")
    if suffix == ".map":
        return load_movingai_map(p)
    if suffix == ".toml":
        return load_scenario(p).grid
    return load_ros_map(p)
