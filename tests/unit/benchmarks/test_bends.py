"""`edgefleet bench bends`: the tracker alone through route bends and departures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.bends import measure
from edgefleet.cli import main
from robot_agent.control.tracking import TrackerConfig


def test_the_smoothed_heading_beats_the_polyline_s_in_every_bend_noise_free() -> None:
    rows = measure(seeds=1, jitter_ms=0.0, rejoin=[0.9])
    bends = {(r["case"], r["smooth_bends"]): r for r in rows if not r["case"].startswith("departure")}
    assert len(bends) == 6
    for case in {c for c, _ in bends}:
        assert bends[(case, True)]["worst_cm"] < bends[(case, False)]["worst_cm"], case
    departures = [r for r in rows if r["case"].startswith("departure")]
    assert len(departures) == 3 and all(0 < r["worst_cm"] < 10 and r["time_s"] > 10 for r in departures)


def test_the_cli_writes_its_rows_and_refuses_bad_arguments(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    out = tmp_path / "bends.json"
    args = ["bench", "bends", "--seeds", "1", "--jitter-ms", "0", "--rejoin", "0.5", "--json", str(out)]
    assert main(args) == 0
    data = json.loads(out.read_text())
    assert data["command"] == "edgefleet bench bends --seeds 1 --jitter-ms 0 --rejoin 0.5"
    assert {r["rejoin"] for r in data["rows"]} == {TrackerConfig().rejoin_lateral_fraction, 0.5}
    assert main(["bench", "bends", "--seeds", "0"]) == 2
    assert main(["bench", "bends", "--rejoin", "1.5"]) == 2
    assert "--seeds must be at least 1" in caplog.text
