"""`edgefleet measure`: one short real sweep (router, edge, robots behind link emulators) writes a complete
report and leaves no process behind."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from edgefleet.cli import COMMANDS
from edgefleet.measure_report import (
    PLOTS,
    REQUIRED_FIELDS,
)
from tests.support.fleet import ROOT, pids_with_arg

MS = 1_000_000


# --- a short real sweep -------------------------------------------------------------------------------


def _central_available() -> bool:
    return "central" in COMMANDS


@pytest.mark.timeout(400)
def test_short_sweep_writes_a_complete_report_and_leaves_no_process(tmp_path: Path) -> None:
    modes = "edge,central" if _central_available() else "edge"
    fleet = f"mtest{os.getpid()}"
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "edgefleet", "measure", "--robots", "2", "--duration", "8"]
    argv += ["--modes", modes, "--delays-ms", "0,100", "--out", str(out), "--fleet", fleet, "--quiet"]
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    proc = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=360)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    report = json.loads((out / "report.json").read_text())
    runs = report["runs"]
    assert [(r["mode"], r["delay_ms"]) for r in runs] == [
        (m, d) for m in modes.split(",") for d in (0.0, 100.0)
    ]
    for r in runs:
        for field in REQUIRED_FIELDS:
            assert field in r, (field, r["name"])
        for field in (
            "uplink_wire_bytes_per_robot_s",
            "downlink_wire_bytes_per_robot_s",
            "max_lateral_dev_m",
            "pose_latency_p99_s",
            "route_latency_p99_s",
        ):
            assert isinstance(r[field], float) and math.isfinite(r[field]), (field, r)
        assert r["uplink_wire_bytes_per_robot_s"] > 0 and r["downlink_wire_bytes_per_robot_s"] > 0
        assert isinstance(r["collisions"], int)
        # sighting-to-route exists only when a sighting caused a replan within the run
        s2r = r["sighting_to_route_p99_s"]
        assert (s2r is None and r["sighting_to_route_count"] == 0) or math.isfinite(s2r)
        assert r["ready"]
        assert abs(r["clock_offset_max_abs_ns"]) < 5 * MS  # one host: the offset estimate is about zero
        # the run's context: every process's share of the cores, the robots' loops from their logs
        assert {"edge", "router", "robots", "observer"} <= set(r["cpu_cores"])
        assert all(0 < c < os.cpu_count() + 0.5 for c in r["cpu_cores"].values()), r["cpu_cores"]
        assert r["robot_loop_rounds"] > 0 and r["robot_tick_cpu_ms"] > 0
        assert isinstance(r["robot_loop_overruns"], int) and r["load_avg_1min"] >= 0
    by = {(r["mode"], r["delay_ms"]): r for r in runs}
    for mode in modes.split(","):  # the emulator's delay shows in the one-way latencies
        assert by[(mode, 100.0)]["pose_latency_p50_s"] > by[(mode, 0.0)]["pose_latency_p50_s"] + 0.08
    assert by[("edge", 100.0)]["route_latency_p50_s"] > 0.09
    for name in (*PLOTS, "report.md", "samples.json"):
        assert (out / name).stat().st_size > 0
    time.sleep(0.5)
    assert pids_with_arg(fleet) == [], "processes of the sweep are still running"
