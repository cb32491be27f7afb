"""End to end: `edgefleet demo` runs its router, edge and robots as processes, exits 0 with a JSON summary,
and leaves no process behind, also when interrupted (issue 4)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.fleet import ROOT, free_port, pids_with_arg, stop_process, wait_for

pytestmark = pytest.mark.timeout(180)

SUMMARY_KEYS = (
    "robots",
    "duration_s",
    "goals_reached",
    "collisions_obstacle",
    "collisions_robot",
    "max_lateral_dev_m",
    "sighting_to_route_p99_s",
)


class Demo:
    """One `edgefleet demo` process on its own port (in its children's command lines: how leftovers are
    found)."""

    def __init__(self, *args: str, log_path: Path) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        argv = [sys.executable, "-m", "edgefleet", "demo", "--port", str(self.port), "--quiet", *args]
        with open(log_path, "wb") as out:
            self.popen = subprocess.Popen(
                argv, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
            )
        self.log_path = log_path

    def leftovers(self) -> list[int]:
        return pids_with_arg(self.endpoint)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]

    def cleanup(self) -> None:
        stop_process(self.popen, grace_s=15.0)
        for pid in self.leftovers():  # a failed test must not leave the demo's children running
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)  # each child leads its own process group
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)


def test_demo_runs_two_robots_and_writes_its_summary(tmp_path: Path) -> None:
    summary_path = tmp_path / "summary.json"
    demo = Demo(
        "--robots",
        "2",
        "--duration",
        "25",
        "--json-summary",
        str(summary_path),
        log_path=tmp_path / "demo.log",
    )
    try:
        code = demo.popen.wait(timeout=120)
        assert code == 0, demo.log()
        summary = json.loads(summary_path.read_text())
        for key in SUMMARY_KEYS:
            assert key in summary, (key, sorted(summary))
        assert summary["robots"] == 2
        assert 20.0 <= summary["duration_s"] <= 26.0
        assert summary["collisions_obstacle"] == 0, summary
        assert summary["collisions_robot"] == 0, summary
        assert all(c == 0 for c in summary["exit_codes"].values()), summary["exit_codes"]
        assert demo.leftovers() == []
    finally:
        demo.cleanup()


def test_demo_interrupted_stops_everything(tmp_path: Path) -> None:
    demo = Demo("--robots", "2", "--duration", "120", log_path=tmp_path / "demo.log")
    try:
        # all children up: router, edge and the two robot processes carry the demo's endpoint
        wait_for(lambda: len(demo.leftovers()) >= 4, 60.0, "the demo's four processes")
        time.sleep(8.0)
        assert demo.popen.poll() is None, demo.log()
        demo.popen.send_signal(signal.SIGINT)  # what Ctrl-C sends it (its children have their own groups)
        code = demo.popen.wait(timeout=45)
        assert code in (0, 130), demo.log()
        wait_for(lambda: demo.leftovers() == [], 5.0, "no process of the demo left")
    finally:
        demo.cleanup()


def test_robots_split_over_processes_start_apart(tmp_path: Path) -> None:
    # 8 robots in 3 processes (3, 3, 2): the scenario lists 4, the other 4 take their start cells from
    # their ids (issue 21; before, each process placed its own unlisted robots on the same cells)
    summary_path = tmp_path / "summary.json"
    demo = Demo(
        *("--robots", "8", "--robots-per-process", "3", "--duration", "15"),
        *("--json-summary", str(summary_path)),
        log_path=tmp_path / "demo.log",
    )
    try:
        assert demo.popen.wait(timeout=150) == 0, demo.log()
        summary = json.loads(summary_path.read_text())
        assert summary["robots_seen"] == 8, summary
        assert summary["collisions_robot"] == 0, summary
        assert summary["min_robot_separation_m"] >= 0.3, summary
    finally:
        demo.cleanup()
