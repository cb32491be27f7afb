"""`edgefleet edge --scenario BAD` as a process: it exits non-zero and names what is wrong and where."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.fleet import ROOT
from tests.support.scenario_files import GOOD_MAP, write_scenario


@pytest.mark.timeout(120)
def test_edgefleet_edge_process_reports_a_bad_scenario(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, "trunc.map", GOOD_MAP[:-9].encode())
    proc = subprocess.run(
        [sys.executable, "-m", "edgefleet", "edge", "--scenario", str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 2
    assert "cannot load scenario" in proc.stderr and "trunc.map" in proc.stderr, proc.stderr
