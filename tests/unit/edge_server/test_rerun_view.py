"""The Rerun live view: log to a saved recording, read it back with rerun.chunk.RrdReader and check it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from edge_server.rerun_view import RerunView, metric_path, occupancy_rgb, robot_color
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


def test_saved_recording_holds_the_fleet_entities(recording: dict[str, dict[str, list[Any]]]) -> None:
    expected = {
        "/world",
        "/world/map",
        "/world/obstacles",
        "/world/robots/r1",
        "/world/robots/r1/heading",
        "/world/robots/r2",
        "/world/robots/r2/heading",
        "/world/routes/r1",
        "/world/sightings/r2",
        "/metrics/plan_time_s",
        "/metrics/traffic/r1/bytes_per_s",
    }
    assert expected <= set(recording)


def test_poses_routes_and_sightings_keep_their_values(recording: dict[str, dict[str, list[Any]]]) -> None:
    r1 = recording["/world/robots/r1"]
    assert r1["Points2D:positions"] == [[[1.0, 2.0]]]
    assert r1["Points2D:labels"] == [["r1"]]
    assert r1["Points2D:radii"][0] == pytest.approx([0.3])
    assert r1["time"][0] == T0_NS + 10
    assert r1["map_version"] == [3]  # the map version in effect when it was logged

    heading = recording["/world/robots/r2/heading"]["Arrows2D:vectors"][0][0]
    assert heading[0] == pytest.approx(0.0, abs=1e-6)
    assert heading[1] > 0  # r2 faces +y

    route = recording["/world/routes/r1"]
    assert route["LineStrips2D:strips"] == [[[[1.0, 2.0], [3.0, 4.0], [5.0, 5.0]]]]
    assert route["map_version"] == [4]

    sightings = recording["/world/sightings/r2"]
    assert sightings["Points2D:positions"] == [[[1.5, 1.5], [2.5, 2.0]]]

    # Obstacle outlines are closed: a rectangle has 5 points, a triangle 4.
    strips = recording["/world/obstacles"]["LineStrips2D:strips"][0]
    assert [len(s) for s in strips] == [5, 4]
    assert strips[0][0] == strips[0][-1]


def test_map_is_placed_in_the_map_frame(recording: dict[str, dict[str, list[Any]]]) -> None:
    m = recording["/world/map"]
    assert m["Transform3D:translation"] == [[[1.0, 2.0, 0.0]]]
    assert m["Transform3D:scale"] == [[[0.5, 0.5, 1.0]]]
    assert m["map_version"] == [3]
    assert m["time"][0] == T0_NS
    image_format = m["Image:format"][0][0]
    assert (image_format["width"], image_format["height"]) == (6, 4)
    assert len(m["Image:buffer"][0][0]) == 6 * 4 * 3


def test_metrics_are_time_series(recording: dict[str, dict[str, list[Any]]]) -> None:
    plan = recording["/metrics/plan_time_s"]
    assert [v[0] for v in plan["Scalars:scalars"]] == pytest.approx([0.012, 0.020])
    assert plan["time"] == [T0_NS + 40, T0_NS + 50]
    assert recording["/metrics/traffic/r1/bytes_per_s"]["Scalars:scalars"] == [[1234.0]]


def test_several_views_coexist_and_forget_robot_clears(tmp_path: Path) -> None:
    a_path, b_path = tmp_path / "a.rrd", tmp_path / "b.rrd"
    a = RerunView("save", path=a_path)
    b = RerunView("save", path=b_path)
    try:
        a.log_poses({"r1": (0.0, 0.0, 0.0, 0.3)}, stamp_ns=T0_NS)
        b.log_metrics({"only_in_b": 1.0}, stamp_ns=T0_NS)
        a.forget_robot("r1", stamp_ns=T0_NS + 1)
    finally:
        a.close()
        b.close()
    in_a, in_b = read_rrd(a_path), read_rrd(b_path)
    assert "/world/robots/r1" in in_a and "/metrics/only_in_b" not in in_a
    assert "/metrics/only_in_b" in in_b and "/world/robots/r1" not in in_b
    for entity in ("/world/robots/r1", "/world/robots/r1/heading", "/world/routes/r1", "/world/sightings/r1"):
        assert any(k.startswith("Clear") for k in in_a[entity]), entity


def test_occupancy_picture_and_helpers() -> None:
    rgb = occupancy_rgb(np.array([[0, 100, -1, 50]], dtype=np.int8))
    assert rgb.shape == (1, 4, 3)
    assert rgb[0, 0].tolist() == [255, 255, 255]
    assert rgb[0, 1].tolist() == [0, 0, 0]
    assert len(set(rgb[0, 2].tolist())) > 1  # unknown is tinted, never a grey that reads as occupancy
    assert rgb[0, 3].tolist() == [128, 128, 128]
    probs = occupancy_rgb(np.array([[0.0, 1.0, np.nan]]))
    assert probs[0, 0].tolist() == [255, 255, 255] and probs[0, 1].tolist() == [0, 0, 0]
    assert probs[0, 2].tolist() == rgb[0, 2].tolist()
    with pytest.raises(ValueError, match="shape"):
        occupancy_rgb(np.zeros(3))
    assert metric_path("plan_time_s") == "metrics/plan_time_s"
    assert metric_path("traffic/r1 pose") == "metrics/traffic/r1\\ pose"
    assert robot_color("r1").tolist() == robot_color("r1").tolist()


def test_bad_arguments_are_value_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="mode"):
        RerunView("bogus")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="path"):
        RerunView("save")
    with pytest.raises(ValueError, match="path"):
        RerunView("serve", path=tmp_path / "x.rrd")
