"""`edgefleet edge --scenario BAD` as a process: it exits non-zero and names what is wrong and where."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.fleet import ROOT

GOOD_MAP = "type octile\nheight 3\nwidth 4\nmap\n@@@@\n@..@\n@@@@\n"
SCENARIO = """name = "bad"
[map]
file = "{map_file}"{resolution}
[[robots]]
id = "r1"
start = [0.75, 0.75, 0.0]
"""


def _scenario(tmp_path: Path, map_name: str, map_bytes: bytes, text: str | None = None) -> Path:
    (tmp_path / map_name).write_bytes(map_bytes)
    path = tmp_path / "scenario.toml"
    resolution = "\nresolution_m = 0.5" if map_name.endswith(".map") else ""  # a ROS map sets its own
    path.write_text(text if text is not None else SCENARIO.format(map_file=map_name, resolution=resolution))
    return path


@pytest.mark.timeout(120)
def test_edgefleet_edge_process_reports_a_bad_scenario(tmp_path: Path) -> None:
    path = _scenario(tmp_path, "trunc.map", GOOD_MAP[:-9].encode())
    proc = subprocess.run(
        [sys.executable, "-m", "edgefleet", "edge", "--scenario", str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 2
    assert "cannot load scenario" in proc.stderr and "trunc.map" in proc.stderr, proc.stderr
