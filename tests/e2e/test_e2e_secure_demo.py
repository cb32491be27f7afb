"""End to end: `edgefleet demo --secure` runs router, edge and robots with mutual TLS and the access rules
of deploy/zenoh (each program its own certificate, robots seeing each other through the edge's fleet
view), reaches goals with zero collisions, exits 0 and leaves no process and no private key behind."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.fleet import ROOT, free_port, pids_with_arg, stop_process

pytestmark = pytest.mark.timeout(300)

# The warehouse's first goals take 40-60 s to reach on this 2-core machine (the plain demo's too).
DURATION_S = 90


def test_secure_demo_reaches_goals_without_collisions(tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    summary_path = tmp_path / "summary.json"
    argv = [sys.executable, "-m", "edgefleet", "demo", "--secure", "--robots", "2"]
    argv += [
        "--duration",
        str(DURATION_S),
        "--port",
        str(port),
        "--quiet",
        "--json-summary",
        str(summary_path),
    ]
    log_path = tmp_path / "demo.log"
    with open(log_path, "wb") as out:
        popen = subprocess.Popen(argv, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        code = popen.wait(timeout=DURATION_S + 120)
        log = log_path.read_text(errors="replace")
        assert code == 0, log[-4000:]
        summary = json.loads(summary_path.read_text())
        assert summary["robots_seen"] == 2, summary
        assert summary["goals_reached"] > 0, summary
        assert summary["collisions_obstacle"] == 0, summary
        assert summary["collisions_robot"] == 0, summary
        assert all(c == 0 for c in summary["exit_codes"].values()), summary["exit_codes"]
        assert pids_with_arg(endpoint) == []
        certs = [line for line in log.splitlines() if "created a new CA in" in line]
        assert certs and not Path(certs[0].rsplit(" ", 1)[1]).exists()  # the temporary keys are gone
    finally:
        stop_process(popen, grace_s=15.0)
        for pid in pids_with_arg(endpoint):  # a failed run must not leave its children running
            stop_process_by_pid(pid)


def stop_process_by_pid(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, signal.SIGKILL)  # each child leads its own process group
