"""The fault suite: every `edgefleet chaos` scenario run as the exact command other tools run, on a small
fleet of real processes, judged from ground truth (issue 7): no collision, no robot driving beyond its
lease, no sighting made during the fault missing at the edge afterwards, and recovery within a bound.

Each run is short (2 robots, a few seconds around the fault). The chaos command stops its own fleet; if
it has to be killed, every process of its fleet (found by the test's unique fleet name) is killed too.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.support.fleet import ROOT, pids_with_arg

pytestmark = pytest.mark.timeout(240)

ROBOTS = 2
LINK_LEASE_S = 2.0  # what the issue asks robots to announce; chaos passes it to every robot
RUN_TIMEOUT_S = 180.0
HOSTILE_DURATION_S = 90
_runs = itertools.count(1)


def chaos(scenario: str, tmp_path: Path, *extra: str) -> dict[str, Any]:
    """Run `edgefleet chaos --scenario SCENARIO` to completion; its JSON findings."""
    fleet = f"faults{os.getpid()}x{next(_runs)}"
    out = tmp_path / "chaos.json"
    argv = [sys.executable, "-m", "edgefleet", "--log-level", "WARNING", "chaos", "--scenario", scenario]
    argv += ["--robots", str(ROBOTS), "--json", str(out), "--duration", "8", "--settle-s", "2"]
    argv += ["--fleet", fleet, "--log-dir", str(tmp_path / "logs"), *extra]
    env = {**os.environ, "RERUN_ANALYTICS": "0", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, start_new_session=True
    )
    try:
        output, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # chaos stops its fleet on SIGINT
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.communicate(timeout=30)
        raise
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for pid in pids_with_arg(f"--fleet {fleet}"):  # whatever of its fleet is left
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)
    text = output.decode(errors="replace")
    assert proc.returncode == 0, f"chaos exited {proc.returncode}:\n{text[-4000:]}"
    result: dict[str, Any] = json.loads(out.read_text())
    assert "error" not in result, result["error"]
    return result


def check_ground_truth(r: dict[str, Any], *, recovery_within_s: float) -> None:
    """The figures every scenario must show."""
    assert r["recovered"], r
    assert r["recovery_s"] is not None and r["recovery_s"] <= recovery_within_s, r["recovery_s"]
    assert r["collisions"] == 0, (r["collisions_robot"], r["collisions_obstacle"])
    assert r["lease_overruns"] == 0, r["lease_overrun_events"]
    if r["sightings_lost"] is not None:  # null only where the edge has no sightings counters
        assert r["sightings_lost"] == 0, r["sightings"]
    assert r["ok"], r["problems"]
    assert all(code in (0, None, -9) for code in r["exit_codes"].values()), r["exit_codes"]


def test_edge_kill_and_restart(tmp_path: Path) -> None:
    r = chaos("edge-kill", tmp_path)
    # a cold edge process (torch, zenoh, the saved state) on this busy machine takes most of it
    check_ground_truth(r, recovery_within_s=30.0)
    assert r["fault"]["new_term"] > r["fault"]["old_term"]


def test_edge_kill_with_a_standby_fails_over_within_3_s(tmp_path: Path) -> None:
    r = chaos("edge-kill-standby", tmp_path)
    check_ground_truth(r, recovery_within_s=5.0)
    assert r["fault"]["new_term"] > r["fault"]["old_term"]
    assert r["fault"]["routes_again_max_s"] is not None
    assert r["fault"]["routes_again_max_s"] <= 3.0, r["fault"]["routes_again_s"]


def test_robot_kill(tmp_path: Path) -> None:
    r = chaos("robot-kill", tmp_path)
    check_ground_truth(r, recovery_within_s=6.0)
    fault = r["fault"]
    assert fault["presence_lost_s"] is not None and fault["presence_lost_s"] <= LINK_LEASE_S, fault
    assert fault["edge_dropped_s"] is not None  # the edge's registry let it go


def test_robot_freeze_is_noticed_within_the_link_lease(tmp_path: Path) -> None:
    r = chaos("robot-freeze", tmp_path)
    check_ground_truth(r, recovery_within_s=8.0)
    fault = r["fault"]
    assert fault["noticed_within_lease"], fault
    assert fault["presence_lost_s"] <= LINK_LEASE_S + 0.5, fault
    # the metrics snapshot the edge serves is refreshed every second: at most that much later
    assert fault["edge_dropped_s"] is not None and fault["edge_dropped_s"] <= LINK_LEASE_S + 1.5, fault


def test_link_cut_of_5_s(tmp_path: Path) -> None:
    r = chaos("link-cut", tmp_path)
    check_ground_truth(r, recovery_within_s=8.0)
    assert r["fault"]["cut_s"] >= 5.0


def test_router_restart(tmp_path: Path) -> None:
    r = chaos("router-restart", tmp_path)
    check_ground_truth(r, recovery_within_s=10.0)


def test_hostile_peer(tmp_path: Path) -> None:
    """A hostile client session on the router (edgefleet.hostile) breaks nothing: no process exits or
    hangs, no forged evidence changes the fused map outside the genuine robots' reach, the genuine robots'
    poses stay fresh at the edge, and the edge says what it rejected (fails until the defences land)."""
    # long enough for a first goal (robots start 20-30 m of aisles from theirs): 8 s would reach none
    r = chaos("hostile-peer", tmp_path, "--duration", str(HOSTILE_DURATION_S))
    assert r["attack_messages"] > 0, r["attack"]
    assert r["crashed_processes"] == 0, r["crashed"]
    assert r["target"]["cells_out_of_reach"] > 0, r["target"]  # else poisoned_cells judges nothing
    assert r["poisoned_cells"] == 0, (r["poisoned_cells_in_target"], r["target"])
    assert r["genuine_pose_age_p99_s"] is not None, r["genuine_pose_age_p99_per_robot_s"]
    assert r["genuine_pose_age_p99_s"] < 1.0, r["genuine_pose_age_p99_per_robot_s"]
    assert not r["silent_robots"], r["genuine_silence_max_s"]  # pose ages count only the poses that came
    assert r["collisions"] == 0, (r["collisions_robot"], r["collisions_obstacle"])
    assert r["goals_reached"] > 0, r["problems"]
    assert r["sightings_lost"] == 0, r["sightings"]
    assert r["rejected_by_reason"] and all(n > 0 for n in r["rejected_by_reason"].values()), r["rejected"]
