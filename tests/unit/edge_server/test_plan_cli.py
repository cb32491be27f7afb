"""`edgefleet plan`: the command-line contract other tools depend on."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from edgefleet.cli import main
from tests.support.paths import MAPS, needs_maps

ROOM_MAP = MAPS / "movingai" / "room-32-32-4.map"
ROOM_SCEN = MAPS / "movingai" / "room-32-32-4-even-1.scen"

TINY_MAP = """type octile
height 6
width 8
map
........
........
...@@...
...@@...
........
........
"""


@pytest.fixture
def tiny_map(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.map"
    p.write_text(TINY_MAP)
    return p


@pytest.mark.parametrize("planner", ["sa", "astar", "thetastar", "visibility", "apf"])
def test_single_problem_prints_one_json_object(
    tiny_map: Path, planner: str, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(
        ["plan", "--map", str(tiny_map), "--start", "0.5,2.5", "--goal", "7.5,3.5", "--planner", planner]
    )
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    row = json.loads(lines[0])
    assert row["ok"] is True
    assert row["start"] == [0.5, 2.5] and row["goal"] == [7.5, 3.5]
    assert row["waypoints"][0] == [0.5, 2.5] and row["waypoints"][-1] == [7.5, 3.5]
    length = sum(math.dist(a, b) for a, b in zip(row["waypoints"], row["waypoints"][1:], strict=False))
    assert row["length"] == pytest.approx(length, rel=1e-4)
    assert row["length"] >= math.dist((0.5, 2.5), (7.5, 3.5))
    assert row["plan_time_s"] >= 0


@needs_maps
def test_scen_prints_one_line_per_problem_in_file_order(capsys: pytest.CaptureFixture[str]) -> None:
    from shared.maps import load_movingai_scen

    rc = main(["plan", "--map", str(ROOM_MAP), "--scen", str(ROOM_SCEN), "--limit", "5", "--planner", "sa"])
    assert rc == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    scen = load_movingai_scen(ROOM_SCEN)[:5]
    assert [r["index"] for r in rows] == [0, 1, 2, 3, 4]
    for row, s in zip(rows, scen, strict=True):
        assert set(row) >= {"index", "start", "goal", "ok", "waypoints", "length", "plan_time_s"}
        assert row["start"] == [s.start[0] + 0.5, s.start[1] + 0.5]  # cell centres
        assert row["goal"] == [s.goal[0] + 0.5, s.goal[1] + 0.5]
        assert row["ok"] is True
        assert row["length"] <= s.optimal_length + 1e-6  # never longer than the 8-connected optimum


def test_bad_input_is_reported(tiny_map: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    assert main(["plan", "--map", str(tiny_map), "--start", "0.5,2.5"]) == 2
    assert "either --start and --goal, or --scen" in caplog.text
    assert (
        main(["plan", "--map", str(tiny_map), "--start", "0.5,2.5", "--goal", "1,1", "--planner", "nope"])
        == 2
    )
    assert "unknown planner 'nope'" in caplog.text
    bad = tmp_path / "bad.map"
    bad.write_text("type octile\nheight 2\nwidth 2\nmap\n..\n.\n")
    assert main(["plan", "--map", str(bad), "--start", "0.5,0.5", "--goal", "1.5,0.5"]) == 2
    assert f"{bad}:6:" in caplog.text
    with pytest.raises(SystemExit):
        main(["plan", "--map", str(tiny_map), "--start", "x,1", "--goal", "1,1"])


def test_blocked_goal_is_a_clean_failure(tiny_map: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "--map", str(tiny_map), "--start", "0.5,0.5", "--goal", "3.5,2.5"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["ok"] is False and row["failure"] == "goal_blocked" and row["waypoints"] == []
