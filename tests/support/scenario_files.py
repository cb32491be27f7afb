"""Scenario files written by a test: a small valid map, and a scenario naming whatever map file is given."""

from __future__ import annotations

from pathlib import Path

GOOD_MAP = "type octile\nheight 3\nwidth 4\nmap\n@@@@\n@..@\n@@@@\n"
SCENARIO = """name = "bad"
[map]
file = "{map_file}"{resolution}
[[robots]]
id = "r1"
start = [0.75, 0.75, 0.0]
"""


def write_scenario(tmp_path: Path, map_name: str, map_bytes: bytes, text: str | None = None) -> Path:
    """`map_bytes` as `map_name` in `tmp_path`, and a scenario on it (or `text`); the scenario's path."""
    (tmp_path / map_name).write_bytes(map_bytes)
    path = tmp_path / "scenario.toml"
    resolution = "\nresolution_m = 0.5" if map_name.endswith(".map") else ""  # a ROS map sets its own
    path.write_text(text if text is not None else SCENARIO.format(map_file=map_name, resolution=resolution))
    return path
