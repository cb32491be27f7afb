"""The Rerun live view's serve mode, as a process: it serves a web viewer and exits."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from edge_server.rerun_view import RerunView
from tests.support.fleet import free_port
from tests.support.paths import ROOT
from tests.support.recordings import read_rrd

pytestmark = pytest.mark.timeout(60)

T0_NS = 1_700_000_000_000_000_000


@pytest.fixture
def recording(tmp_path: Path) -> dict[str, dict[str, list[Any]]]:
    path = tmp_path / "fleet.rrd"
    grid = np.zeros((4, 6), dtype=np.int8)
    grid[1, 2] = 100
    grid[0, 0] = -1
    with RerunView("save", path=path, application_id="edgefleet-test") as view:
        view.log_map(grid, origin_xy=(1.0, 2.0), resolution_m=0.5, version=3, stamp_ns=T0_NS)
        view.log_obstacles(
            [(0.0, 0.0, 1.0, 1.0), np.array([[2.0, 2.0], [3.0, 2.0], [3.0, 3.0]])], stamp_ns=T0_NS
        )
        view.log_poses({"r1": (1.0, 2.0, 0.0, 0.3), "r2": (3.0, 4.0, np.pi / 2, 0.25)}, stamp_ns=T0_NS + 10)
        view.log_routes({"r1": [[1.0, 2.0], [3.0, 4.0], [5.0, 5.0]]}, stamp_ns=T0_NS + 20, map_version=4)
        view.log_sightings("r2", [[1.5, 1.5], [2.5, 2.0]], stamp_ns=T0_NS + 30)
        view.log_metrics({"plan_time_s": 0.012, "traffic/r1/bytes_per_s": 1234.0}, stamp_ns=T0_NS + 40)
        view.log_metrics({"plan_time_s": 0.020}, stamp_ns=T0_NS + 50)
    assert path.stat().st_size > 0
    return read_rrd(path)


def test_serve_mode_serves_a_web_viewer_and_exits() -> None:
    # In a child process: the web viewer's server lives as long as its process.
    grpc_port, web_port = free_port(), free_port()
    script = textwrap.dedent(
        f"""
        import time, urllib.request
        from edge_server.rerun_view import RerunView
        view = RerunView("serve", grpc_port={grpc_port}, web_port={web_port})
        view.log_metrics({{"x": 1.0}}, stamp_ns=time.time_ns())
        assert urllib.request.urlopen("http://localhost:{web_port}/", timeout=10).status == 200
        assert view.url is not None and "{grpc_port}" in view.url
        view.close()
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
