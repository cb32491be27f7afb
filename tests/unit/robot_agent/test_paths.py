"""Reference paths: projection, signed deviations, the self-crossing figure-8, polyline files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot_agent.paths import (
    PathFileError,
    ReferencePath,
    figure_8,
    load_polyline,
    named_path,
    s_curve,
    straight,
)


def test_lateral_deviation_is_signed_left_positive() -> None:
    path = straight(10.0)
    left = path.project(3.0, 0.2)
    right = path.project(3.0, -0.3)
    assert left.lateral_dev_m == pytest.approx(0.2)
    assert right.lateral_dev_m == pytest.approx(-0.3)
    assert left.s_m == pytest.approx(3.0)
    assert left.path_heading_rad == pytest.approx(0.0)
    assert left.remaining_m == pytest.approx(7.0)


def test_projection_on_a_heading_path() -> None:
    path = ReferencePath([[0, 0], [0, 5]])  # heading +90°
    pr = path.project(-0.5, 2.0)  # to the left of a path going north is -x
    assert pr.lateral_dev_m == pytest.approx(0.5)
    assert pr.path_heading_rad == pytest.approx(math.pi / 2)


def test_s_curve_curvature_sign_and_peak() -> None:
    path = s_curve()
    k = np.array(
        [path.project(*path.point_at(s)).curvature_1pm for s in np.linspace(0.0, path.length_m, 400)]
    )
    peak = 2.5 / 2 * (math.pi / 8.0) ** 2
    assert k.max() == pytest.approx(peak, rel=0.1)
    assert k.min() == pytest.approx(-peak, rel=0.1)


def test_windowed_projection_does_not_jump_branches_at_the_crossing() -> None:
    path = figure_8()
    hint: int | None = None
    s_prev = 0.0
    for s in np.arange(0.0, path.length_m - 0.1, 0.1):
        x, y = path.point_at(float(s))
        pr = path.project(x, y, hint=hint)
        hint = pr.segment
        assert pr.s_m >= s_prev - 1e-6  # progress is monotonic through the crossing at the origin
        assert abs(pr.lateral_dev_m) < 1e-6
        s_prev = pr.s_m


def test_polyline_text_and_json(tmp_path: Path) -> None:
    txt = tmp_path / "p.txt"
    txt.write_text("# a path\n0,0\n4 0\n\n4,3  # corner\n")
    path = load_polyline(txt)
    assert path.length_m == pytest.approx(7.0)
    js = tmp_path / "p.json"
    js.write_text("[[0, 0], [0, 2]]")
    assert named_path(str(js)).length_m == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("name", "text", "where"),
    [
        ("bad.txt", "0,0\n1,x\n", ":2:"),
        ("short.txt", "0,0\n", "at least two"),
        ("three.txt", "0,0\n1,2,3\n", ":2:"),
        ("inf.txt", "0,0\ninf,1\n", ":2:"),
        ("bad.json", "[[0,0],\n[1]]", "item 1"),
        ("syntax.json", "[[0,0],\n[1,", ":2:"),
    ],
)
def test_malformed_polyline_names_file_and_line(tmp_path: Path, name: str, text: str, where: str) -> None:
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(PathFileError) as err:
        load_polyline(f)
    assert str(f) in str(err.value)
    assert where in str(err.value)


def test_missing_polyline_file(tmp_path: Path) -> None:
    with pytest.raises(PathFileError, match="cannot read"):
        load_polyline(tmp_path / "nope.txt")


def test_path_headings_wrap_as_the_scalar_wrap_angle_does() -> None:
    from robot_agent.paths import _wrap_angles, wrap_angle

    rng = np.random.default_rng(0)
    a = np.concatenate(
        [rng.uniform(-20.0, 20.0, 20_000), [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, 3 * math.pi]]
    )
    wrapped = _wrap_angles(a)
    expected = np.array([wrap_angle(float(v)) for v in a])
    assert np.array_equal(wrapped, expected) and np.array_equal(np.signbit(wrapped), np.signbit(expected))


def test_the_bend_smoothed_heading_turns_through_each_vertex_continuously() -> None:
    path = ReferencePath([(0.0, 0.0), (0.1, 0.0), (0.2, 0.1), (0.3, 0.1)])  # +45° at x 0.1, -45° at x 0.2
    eighth = math.pi / 8
    assert path.heading_at(0, 0.0) == pytest.approx(0.0)  # no vertex before the start
    assert path.heading_at(0, 0.05) == pytest.approx(eighth / 2)
    assert path.heading_at(0, path.s[1]) == pytest.approx(eighth) == path.heading_at(1, path.s[1])
    assert path.heading_at(1, path.s[2]) == pytest.approx(eighth) == path.heading_at(2, path.s[2])
    assert path.heading_at(2, path.s[3]) == pytest.approx(0.0)
    assert path.heading_at(2, 99.0) == pytest.approx(0.0)  # clamped to the segment
    long = ReferencePath([(0.0, 0.0), (1.0, 0.0), (2.0, 1.0)])  # segments over SMOOTH_SEGMENT_M
    assert long.heading_at(0, 1.0) == 0.0 and long.heading_at(1, long.s[1]) == pytest.approx(math.pi / 4)
