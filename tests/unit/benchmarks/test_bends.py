"""`edgefleet bench bends`: the tracker alone through route bends and departures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.bends import SHARP, _case, measure
from edgefleet.cli import main
from robot_agent.control.tracking import TrackerConfig


def test_the_smoothed_heading_beats_the_polyline_s_in_every_bend_noise_free() -> None:
    rows = measure(seeds=1, jitter_ms=0.0, rejoin=[0.9])
    sharp = [r for r in rows if r["case"] in SHARP]
    assert len(sharp) == 4
    for case in SHARP:  # the bend speed cap slows the robot into the corner
        off, on = (r for r in sharp if r["case"] == case)
        assert off["bend_wheel_share"] == 0 < on["bend_wheel_share"]
        assert on["time_s"] > off["time_s"], case
    rows = [r for r in rows if r["case"] not in SHARP]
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


@pytest.mark.parametrize("case", list(SHARP))
def test_the_bend_speed_cap_keeps_sharp_corners_closer_with_noise_and_jitter(case: str) -> None:
    """4 seeds with the fleet's noise and 10 ms of timing jitter: the ticks that last longer cost most
    where the robot turns fastest (noise-free, one seed, the 135° corner is 2 mm worse with the cap)."""
    off = _case(SHARP[case], 0.0, TrackerConfig(bend_wheel_share=0.0), 4, 0.01)
    on = _case(SHARP[case], 0.0, TrackerConfig(), 4, 0.01)
    assert on["worst_cm"] < off["worst_cm"] - 0.5, (on, off)
