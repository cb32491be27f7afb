"""`edgefleet bench throughput` run whole on a small fleet: real router, edge and robot processes, two
planners in one sweep. It writes the JSON every run is in (the keys issue 21 asks for), the report with
its A/B table, and both plots; the fleet it watched did work (tasks, a route for every goal) without a
collision, and every process it started is gone afterwards."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from edgefleet.cli import main
from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(420)

KEYS = (
    "collisions",
    "near_misses",
    "min_gap_m",
    "deadlocks",
    "longest_deadlock_s",
    "tasks_per_robot_hour",
    "free_flow_ratio",
    "goal_to_route_p99_s",
    "sighting_to_route_p99_s",
    "max_lateral_dev_m",
    "planner",
    "robots",
)


def _fleet_processes() -> list[str]:
    out = subprocess.run(["pgrep", "-af", "edgefleet (router|edge|robot) "], capture_output=True, text=True)
    return [line for line in out.stdout.splitlines() if "pgrep" not in line]


def test_a_small_sweep_writes_every_figure_and_leaves_no_process(tmp_path: Path) -> None:
    before = set(_fleet_processes())
    out_json = tmp_path / "t.json"
    argv = ["bench", "throughput", "--robots", "3", "--duration-min", "1.0"]
    argv += ["--planners", "visibility,tiered"]
    argv += ["--scenarios", str(ROOT / "scenarios" / "warehouse-small.toml"), "--processes", "1"]
    argv += ["--pallets", "1"]
    assert main([*argv, "--json", str(out_json), "--out", str(tmp_path), "--quiet"]) == 0
    doc = json.loads(out_json.read_text())
    assert [r["planner"] for r in doc["runs"]] == ["visibility", "tiered"]
    for run in doc["runs"]:
        missing = [k for k in KEYS if k not in run]
        assert not missing, missing
        assert run["robots"] == 3 and run["duration_s"] >= 60.0
        assert run["collisions"] == 0
        assert run["gap_samples"] > 300  # 10 Hz for a minute: the gaps were watched throughout
        assert run["edge_goal_to_route_count"] >= 3  # every robot got a route for a goal, and said so
        assert sum(v for v in run["time_shares"].values()) == pytest.approx(1.0)
        assert run["plan_ticks"] > 0
        assert run["pallets"] == 1 and run["deadlock_resolution"] is True
        assert isinstance(run["shutdown_exit_codes"], dict)  # a process that had to be killed is named
        loops = run["control_loops"]  # the one robot process's loop, from its log
        assert list(loops) == ["robot-0"] and loops["robot-0"]["rounds"] > 1000
        # the host's cores shared as in bench fleet: the fleet view, real-time network threads and loops
        assert {k: run["spec"][k] for k in ("others_from", "net_priority", "loop_priority")} == {
            "others_from": "edge",
            "net_priority": 10,
            "loop_priority": 5,
        }
    assert sum(r["tasks"] for r in doc["runs"]) > 0  # the small hall's stations are a few metres apart
    text = (tmp_path / "throughput.md").read_text()
    assert "| warehouse-small | 3 |" in text and "tiered ÷ visibility" in text
    assert (tmp_path / "throughput.png").stat().st_size > 0
    assert (tmp_path / "throughput-shares.png").stat().st_size > 0
    assert set(_fleet_processes()) <= before
