"""Map and scenario loaders: every real benchmark map, the project's scenarios, and malformed files."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import shared.maps
from shared.geometry import Circle, ConvexPolygon, ObstacleSet
from shared.maps import (
    OCCUPIED,
    UNKNOWN,
    MapFormatError,
    OccupancyGrid,
    load_map,
    load_movingai_map,
    load_movingai_scen,
    load_ros_map,
    load_scenario,
    occupancy_from_pixels,
    read_pgm,
)
from tests.support.paths import MAPS, needs_maps

REPO = Path(__file__).resolve().parents[3]
SCENARIOS = REPO / "scenarios"

# the maps' own documentation: size (width x height) and blocked fraction
MOVINGAI = {
    "warehouse-10-20-10-2-1": (161, 63, 0.438),
    "warehouse-10-20-10-2-2": (170, 84, 0.315),
    "warehouse-20-40-10-2-2": (340, 164, 0.305),
    "room-32-32-4": (32, 32, 0.334),
    "random-32-32-10": (32, 32, 0.100),
}
SCEN_COUNTS = {
    "random-32-32-10-even-1": 90,
    "random-32-32-10-random-1": 461,
    "room-32-32-4-even-1": 130,
    "room-32-32-4-random-1": 341,
    "warehouse-10-20-10-2-1-even-1": 450,
    "warehouse-10-20-10-2-1-random-1": 1000,
    "warehouse-10-20-10-2-2-even-1": 490,
    "warehouse-10-20-10-2-2-random-1": 1000,
    "warehouse-20-40-10-2-2-even-1": 1000,
    "warehouse-20-40-10-2-2-random-1": 1000,
}
# yaml: (width, height, resolution_m, origin_x_m, origin_y_m)
ROS = {
    "nav2_depot/depot.yaml": (604, 307, 0.05, 0.0, 0.0),
    "nav2_warehouse/warehouse.yaml": (1006, 1674, 0.03, -15.1, -25.0),
    "turtlebot3_world/map.yaml": (384, 384, 0.05, -10.0, -10.0),
}


def write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def check(exc: pytest.ExceptionInfo[MapFormatError], path: Path, line: int | None) -> None:
    err = exc.value
    assert err.path == path
    assert err.line == line, str(err)
    where = f"{path}:{line}: " if line is not None else f"{path}: "
    assert str(err).startswith(where)


def test_public_api_is_all() -> None:
    modules = {"errors", "grid", "lanes", "loader", "movingai", "ros", "scenario", "tomlcheck"}
    public = {n for n in dir(shared.maps) if not n.startswith("_")} - modules
    assert public == set(shared.maps.__all__)


def test_error_format_and_pickling() -> None:
    err = MapFormatError("a/b.map", "bad row", line=7)
    assert str(err) == "a/b.map:7: bad row" and err.line == 7 and err.message == "bad row"
    assert str(MapFormatError("x.yaml", "missing key")) == "x.yaml: missing key"
    assert isinstance(err, ValueError)
    back = pickle.loads(pickle.dumps(err))
    assert (back.path, back.line, back.message) == (err.path, 7, "bad row")


# --- the real benchmark maps -----------------------------------------------------------------


@needs_maps
@pytest.mark.parametrize("name", sorted(MOVINGAI))
def test_movingai_maps(name: str) -> None:
    width, height, blocked = MOVINGAI[name]
    grid = load_movingai_map(MAPS / "movingai" / f"{name}.map")
    assert (grid.width, grid.height, grid.resolution_m, grid.name) == (width, height, 1.0, name)
    assert grid.blocked().mean() == pytest.approx(blocked, abs=0.0005)
    assert set(np.unique(grid.occupancy)) <= {0, OCCUPIED}
    # row 0 of the file is grid row 0 (y in [0, 1])
    first_row = (MAPS / "movingai" / f"{name}.map").read_text().splitlines()[4]
    assert "".join("@" if v else "." for v in grid.blocked()[0]) == first_row.replace("T", "@")
    assert load_map(MAPS / "movingai" / f"{name}.map").occupancy.tobytes() == grid.occupancy.tobytes()


@needs_maps
def test_every_movingai_file_is_covered() -> None:
    assert {p.stem for p in (MAPS / "movingai").glob("*.map")} == set(MOVINGAI)
    assert {p.stem for p in (MAPS / "movingai").glob("*.scen")} == set(SCEN_COUNTS)
    assert {str(p.relative_to(MAPS / "ros")) for p in (MAPS / "ros").glob("*/*.yaml")} == set(ROS)


@needs_maps
@pytest.mark.parametrize("name", sorted(SCEN_COUNTS))
def test_movingai_scenarios(name: str) -> None:
    problems = load_movingai_scen(MAPS / "movingai" / f"{name}.scen")
    assert len(problems) == SCEN_COUNTS[name]
    map_name = problems[0].map_name
    grid = load_movingai_map(MAPS / "movingai" / map_name)
    assert name.startswith(Path(map_name).stem)
    blocked = grid.blocked()
    for p in problems:
        assert (p.map_name, p.width, p.height) == (map_name, grid.width, grid.height)
        assert not blocked[p.start[1], p.start[0]], f"line {p.line}: start in a blocked cell"
        assert not blocked[p.goal[1], p.goal[0]], f"line {p.line}: goal in a blocked cell"
        assert p.optimal_length >= 0
    assert grid.is_free_point([p.start_xy for p in problems]).all()
    assert grid.is_free_point([p.goal_xy for p in problems]).all()
    assert problems[0].line == 2
    assert problems[0].start_xy == (problems[0].start[0] + 0.5, problems[0].start[1] + 0.5)


@needs_maps
@pytest.mark.parametrize("rel", sorted(ROS))
def test_ros_maps(rel: str) -> None:
    width, height, resolution, ox, oy = ROS[rel]
    grid = load_ros_map(MAPS / "ros" / rel)
    assert (grid.width, grid.height) == (width, height)
    assert (grid.resolution_m, grid.origin_x_m, grid.origin_y_m) == (resolution, ox, oy)
    assert set(np.unique(grid.occupancy)) <= {UNKNOWN, 0, OCCUPIED}
    assert 0 < (grid.occupancy == OCCUPIED).mean() < 0.5
    # the image's top row is the grid's last row
    pixels, maxval = read_pgm(MAPS / "ros" / rel.replace(".yaml", ".pgm"))
    assert maxval == 255
    assert np.array_equal(grid.occupancy[-1] == OCCUPIED, (255 - pixels[0].astype(float)) / 255 > 0.65)
    assert load_map(MAPS / "ros" / rel).occupancy.shape == (height, width)


@needs_maps
def test_grid_obstacles_cover_the_warehouse_map() -> None:
    grid = load_ros_map(MAPS / "ros" / "nav2_warehouse" / "warehouse.yaml")
    polys = grid.obstacles()
    area = sum((p.bounds()[2] - p.bounds()[0]) * (p.bounds()[3] - p.bounds()[1]) for p in polys)
    assert area == pytest.approx(grid.blocked().sum() * grid.resolution_m**2, rel=1e-9)
    free_cells = np.argwhere(~grid.blocked())[::997][:, ::-1]
    blocked_cells = np.argwhere(grid.blocked())[::997][:, ::-1]
    oset = ObstacleSet(polys)
    assert not oset.contains_any(grid.cell_center(free_cells)).any()
    assert oset.contains_any(grid.cell_center(blocked_cells)).all()
    known_only = grid.obstacles(unknown_is_blocked=False)
    assert len(known_only) > 0


def test_grid_obstacles_seal_diagonal_pinches() -> None:
    occ = np.zeros((2, 2), dtype=np.int8)
    occ[0, 0] = occ[1, 1] = OCCUPIED
    grid = OccupancyGrid(occ, resolution_m=0.5, origin_x_m=1.0)
    a, b = np.array([1.0, 1.0]), np.array([2.0, 0.0])  # the free diagonal through the pinch (1.5, 0.5)
    assert not ObstacleSet(grid.obstacles()).segments_hit(a[None], b[None])[0]
    assert ObstacleSet(grid.obstacles(seal_diagonal_pinches=True)).segments_hit(a[None], b[None])[0]


# --- Moving AI: malformed files --------------------------------------------------------------

GOOD_MAP = "type octile\nheight 3\nwidth 4\nmap\n@@@@\n@.T.\n....\n"


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        ("type grid\nheight 3\nwidth 4\nmap\n", 1, "type octile"),
        ("type octile\nheight x\nwidth 4\nmap\n", 2, "integer"),
        ("type octile\nheight 3\nmap\n@@@@\n", 3, "no 'width'"),
        ("type octile\nheight 3\nwidth 4\nmapp\n", 4, "expected 'height H'"),
        ("type octile\nheight 3\nwidth 4\nmap\n@@@@\n@.T\n....\n", 6, "3 characters, expected width 4"),
        ("type octile\nheight 3\nwidth 4\nmap\n@@@@\n@.X.\n....\n", 6, "unknown map character 'X'"),
        ("type octile\nheight 3\nwidth 4\nmap\n@@@@\n@...\n", 7, "expected 3 map rows"),
        ("type octile\nheight 3\nwidth 4\nmap\n@@@@\n@...\n....\n....\n", 8, "text after"),
        ("", 1, "type octile"),
    ],
)
def test_bad_movingai_maps(tmp_path: Path, text: str, line: int, match: str) -> None:
    path = write(tmp_path / "bad.map", text)
    with pytest.raises(MapFormatError, match=match) as exc:
        load_movingai_map(path)
    check(exc, path, line)


def test_movingai_map_orientation_and_terrain(tmp_path: Path) -> None:
    grid = load_movingai_map(write(tmp_path / "ok.map", GOOD_MAP.replace("\n", "\r\n")))
    assert grid.occupancy.tolist() == [[100] * 4, [100, 0, 100, 0], [0] * 4]
    assert grid.is_free_point([[1.5, 1.5], [0.5, 2.5]]).all()
    assert not grid.is_free_point([[0.5, 0.5], [2.5, 1.5]]).any()
    swamp = load_movingai_map(write(tmp_path / "t.map", "type octile\nheight 1\nwidth 7\nmap\n.GS@OTW\n"))
    assert swamp.occupancy.tolist() == [[0, 0, 0, 100, 100, 100, 100]]


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        ("version 2\n", 1, "version 1"),
        ("1\tm.map\t4\t3\t0\t0\t1\t1\t1.4\n", 1, "version 1"),
        ("version 1\n0\tm.map\t4\t3\t0\t0\t1\t1\t1.4\n0\tm.map\t4\t3\t0\t0\t1\n", 3, "expected 9 fields"),
        ("version 1\n0\tm.map\t4\tthree\t0\t0\t1\t1\t1.4\n", 2, "height must be an integer"),
        ("version 1\n\n0\tm.map\t4\t3\t0\t0\t9\t1\t1.4\n", 3, r"goal \(9, 1\) lies outside"),
        ("version 1\n0\tm.map\t4\t3\t0\t0\t1\t1\tlong\n", 2, "optimal_length"),
    ],
)
def test_bad_scen_files(tmp_path: Path, text: str, line: int, match: str) -> None:
    path = write(tmp_path / "bad.scen", text)
    with pytest.raises(MapFormatError, match=match) as exc:
        load_movingai_scen(path)
    check(exc, path, line)


@settings(max_examples=150)
@given(st.binary(max_size=200), st.sampled_from(["map", "scen", "pgm"]), st.booleans())
def test_any_bytes_give_a_result_or_a_map_format_error(
    tmp_path_factory: pytest.TempPathFactory, data: bytes, kind: str, with_header: bool
) -> None:
    header = {"map": b"type octile\nheight 2\nwidth 2\nmap\n", "scen": b"version 1\n", "pgm": b"P5\n"}[kind]
    path = tmp_path_factory.mktemp("fuzz") / f"f.{kind}"
    path.write_bytes(header + data if with_header else data)
    loader = {"map": load_movingai_map, "scen": load_movingai_scen, "pgm": read_pgm}[kind]
    try:
        loader(path)
    except MapFormatError as err:
        assert err.path == path


# --- ROS map_server: malformed files and modes ------------------------------------------------


def pgm_p5(pixels: np.ndarray, maxval: int = 255, comment: bool = True) -> bytes:
    h, w = pixels.shape
    head = b"P5\n" + (b"# test image\n" if comment else b"") + f"{w} {h}\n{maxval}\n".encode()
    data = pixels.astype(">u2" if maxval > 255 else np.uint8).tobytes()
    return head + data


YAML = """\
image: m.pgm
resolution: 0.1
origin: [1.0, -2.0, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
"""
IMAGE = np.array([[0, 254, 205], [255, 100, 0]], dtype=np.uint8)  # top row first


def ros_map(tmp_path: Path, yaml_text: str = YAML, image: bytes | None = None) -> Path:
    write(tmp_path / "m.pgm", image if image is not None else pgm_p5(IMAGE))
    return write(tmp_path / "m.yaml", yaml_text)


def test_ros_map_small(tmp_path: Path) -> None:
    grid = load_ros_map(ros_map(tmp_path))
    assert (grid.resolution_m, grid.origin_x_m, grid.origin_y_m, grid.name) == (0.1, 1.0, -2.0, "m")
    # flipped: the image's bottom row is grid row 0; 100 -> p = 0.61: unknown
    assert grid.occupancy.tolist() == [[0, -1, 100], [100, 0, -1]]


def test_ros_map_negate_scale_raw_and_ascii_pgm(tmp_path: Path) -> None:
    grid = load_ros_map(ros_map(tmp_path, YAML.replace("negate: 0", "negate: 1")))
    assert grid.occupancy.tolist() == [[100, -1, 0], [0, 100, 100]]
    scale = load_ros_map(ros_map(tmp_path, YAML + "mode: scale\n"))
    assert scale.occupancy[0, 1] == 1 + int(98 * ((155 / 255) - 0.196) / (0.65 - 0.196))
    assert scale.occupancy[1, 2] == 1 + int(98 * ((50 / 255) - 0.196) / (0.65 - 0.196))
    raw = load_ros_map(ros_map(tmp_path, YAML + "mode: raw\n"))
    assert raw.occupancy.tolist() == [[-1, 100, 0], [0, -1, -1]]
    ascii_pgm = b"P2\n# ascii\n3 2\n255\n0 254 205\n255 100 0\n"
    assert load_ros_map(ros_map(tmp_path, image=ascii_pgm)).occupancy.tolist() == [[0, -1, 100], [100, 0, -1]]
    wide = pgm_p5(IMAGE.astype(np.uint16) * 4, maxval=1020)
    assert load_ros_map(ros_map(tmp_path, image=wide)).occupancy.tolist() == [[0, -1, 100], [100, 0, -1]]
    pixels, maxval = read_pgm(tmp_path / "m.pgm")
    assert maxval == 1020 and pixels.dtype == np.uint16 and pixels[1, 0] == 1020


def test_ros_yaml_extra_keys_from_other_tools_are_ignored_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = ros_map(tmp_path, YAML + "map_name: depot\n")
    grid = load_ros_map(path)
    assert grid.resolution_m == pytest.approx(0.1)
    assert f"{path}:7: ignoring unknown key 'map_name'" in caplog.text


def test_occupancy_from_pixels_rejects_unknown_mode() -> None:
    with pytest.raises(ValueError, match="mode"):
        occupancy_from_pixels(IMAGE.astype(np.uint16), 255, mode="binary")


@pytest.mark.parametrize(
    ("yaml_text", "line", "match"),
    [
        (
            YAML.replace("resolution:", "resolutoin:"),
            2,
            "unknown key 'resolutoin' \\(did you mean 'resolution'\\?\\)",
        ),
        (YAML.replace("negate: 0\n", ""), None, "missing key 'negate'"),
        (YAML.replace("resolution: 0.1", "resolution: fine"), 2, "'resolution' must be a finite number"),
        (YAML.replace("resolution: 0.1", "resolution: -0.1"), 2, "must be > 0"),
        (YAML.replace("[1.0, -2.0, 0.0]", "[1.0, -2.0]"), 3, r"\[x, y, yaw\]"),
        (YAML.replace("[1.0, -2.0, 0.0]", "[1.0, -2.0, 0.5]"), 3, "rotated"),
        (YAML.replace("negate: 0", "negate: 2"), 4, "0 or 1"),
        (YAML.replace("0.65", "1.5"), 5, r"\[0, 1\]"),
        (YAML + "mode: fuzzy\n", 7, "'mode' must be one of"),
        (YAML + "resolution: 0.2\n", 7, "duplicate key 'resolution'"),
        (YAML.replace("origin: [1.0, -2.0, 0.0]", "origin: [1.0, -2.0, 0.0"), 4, "invalid YAML"),
        ("- a\n- b\n", 1, "mapping"),
        (YAML.replace("m.pgm", "missing.pgm"), 1, "image file not found"),
    ],
)
def test_bad_ros_yaml(tmp_path: Path, yaml_text: str, line: int | None, match: str) -> None:
    path = ros_map(tmp_path, yaml_text)
    with pytest.raises(MapFormatError, match=match) as exc:
        load_ros_map(path)
    check(exc, path, line)


@pytest.mark.parametrize(
    ("image", "line", "match"),
    [
        (pgm_p5(IMAGE)[:-2], None, "truncated PGM"),
        (b"P2\n3 2\n255\n0 1 2 3\n", None, "truncated PGM"),
        (b"P6\n3 2\n255\n" + bytes(18), 1, "not a PGM"),
        (b"P5\n# c\n3 x\n255\n" + bytes(6), 3, "height must be a positive integer"),
        (b"P5\n3 2\n", 2, "header ends before maxval"),
        (b"P5\n3 2\n100\n" + bytes([0, 0, 0, 0, 0, 200]), None, "exceeds maxval"),
    ],
)
def test_bad_pgm(tmp_path: Path, image: bytes, line: int | None, match: str) -> None:
    path = ros_map(tmp_path, image=image)
    with pytest.raises(MapFormatError, match=match) as exc:
        load_ros_map(path)
    check(exc, tmp_path / "m.pgm", line)


def test_load_map_dispatch_errors(tmp_path: Path) -> None:
    with pytest.raises(MapFormatError, match="unknown map file type") as exc:
        load_map(write(tmp_path / "m.png", b""))
    check(exc, tmp_path / "m.png", None)
    with pytest.raises(MapFormatError, match="no such file") as exc:
        load_map(tmp_path / "absent.map")
    check(exc, tmp_path / "absent.map", None)


# --- scenario TOML ---------------------------------------------------------------------------

SCENARIO = """\
name = "tiny"

[map]
rows = [
  "@@@@@@",
  "@....@",
  "@.@@.@",
  "@....@",
  "@@@@@@",
]
resolution_m = 0.5

[[robots]]
id = "r1"
start = [0.75, 0.75, 0.0]
goal = [2.25, 1.75]

[[robots]]
id = "r2"
start = [2.25, 0.75, 3.14]
radius_m = 0.2

[[stations]]
name = "s1"
position = [0.75, 1.75]

[[hidden_obstacles]]
kind = "circle"
center = [1.5, 1.75]
radius_m = 0.1

[[hidden_obstacles]]
kind = "polygon"
vertices = [[0.6, 1.1], [0.9, 1.1], [0.75, 1.4]]

[[hidden_obstacles]]
kind = "box"
min = [2.1, 1.1]
max = [2.4, 1.3]
"""


def line_of(text: str, needle: str, occurrence: int = 1) -> int:
    lines = [k + 1 for k, line in enumerate(text.splitlines()) if needle in line]
    return lines[occurrence - 1]


def test_scenario_inline(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path / "s.toml", SCENARIO))
    assert sc.name == "tiny" and sc.path == tmp_path / "s.toml"
    assert (sc.grid.width, sc.grid.height, sc.grid.resolution_m) == (6, 5, 0.5)
    assert sc.grid.blocked()[2].tolist() == [True, False, True, True, False, True]  # row 2: y in [1, 1.5]
    assert [r.robot_id for r in sc.robots] == ["r1", "r2"]
    assert sc.robot("r1").goal == (2.25, 1.75) and sc.robot("r2").goal is None
    assert sc.robot("r2").radius_m == 0.2 and sc.robot("r1").radius_m == 0.25
    assert sc.station("s1").position == (0.75, 1.75)
    circle, tri, box = sc.hidden_obstacles
    assert circle == Circle(1.5, 1.75, 0.1)
    assert isinstance(tri, ConvexPolygon) and len(tri.vertices) == 3
    assert box == ConvexPolygon.rectangle(2.1, 1.1, 2.4, 1.3)
    assert load_map(tmp_path / "s.toml").occupancy.tobytes() == sc.grid.occupancy.tobytes()


def test_scenario_with_map_files(tmp_path: Path) -> None:
    write(tmp_path / "m.map", GOOD_MAP)
    text = 'name = "f"\n[map]\nfile = "m.map"\nresolution_m = 2.0\n[[robots]]\nid = "a"\nstart = [3, 5, 0]\n'
    sc = load_scenario(write(tmp_path / "s.toml", text))
    assert (sc.grid.width, sc.grid.height, sc.grid.resolution_m) == (4, 3, 2.0)
    ros_map(tmp_path)
    sc = load_scenario(write(tmp_path / "r.toml", 'name = "r"\n[map]\nfile = "m.yaml"\n'))
    assert sc.grid.origin_x_m == 1.0 and sc.robots == ()


SCENARIO_ERRORS = [
    # (replace this, with that, the line's marker (text on the bad line, or a line number), message)
    ('id = "r1"', 'idd = "r1"', "idd", r"robots\[0\]\.idd: unknown field"),
    ('name = "tiny"', 'name = "tiny"\ncolour = "red"', "colour", r"colour: unknown field"),
    ("radius_m = 0.2", 'radius_m = "big"', 'radius_m = "big"', r"robots\[1\]\.radius_m: Expected `float`"),
    ("start = [2.25, 0.75, 3.14]", "start = [2.25, 0.75]", "start = [2.25, 0.75]", "length 3"),
    ('id = "r2"\n', "", "[[robots]]#2", r"robots\[1\]: Object missing required field `id`"),
    ('kind = "box"', 'kind = "bx"', 'kind = "bx"', r"hidden_obstacles\[2\]\.kind: Invalid value 'bx'"),
    ("goal = [2.25, 1.75]", "goal = [1.5, 1.25]", "goal = [1.5", "blocked cell"),
    ("start = [0.75, 0.75, 0.0]", "start = [1.25, 1.25, 0.0]", "start = [1.25", "blocked cell"),
    ("position = [0.75, 1.75]", "position = [9.0, 1.75]", "position", "outside the map"),
    ("start = [0.75, 0.75, 0.0]", "start = [0.75, 1.25, 0.0]", "start = [0.75, 1.25", "hidden obstacle 1"),
    ('id = "r2"', 'id = "r1"', 'id = "r1"#2', "duplicate robot id 'r1'"),
    ('id = "r2"', 'id = "-r2"', 'id = "-r2"', "invalid robot id"),
    ('id = "r2"', 'id = "r 2"', 'id = "r 2"', "invalid robot id"),
    ("radius_m = 0.2", "radius_m = 0.0", "radius_m = 0.0", "must be a positive number"),
    ('"@.@@.@",', '"@.@X.@",', '"@.@X.@"', "unknown map character 'X' in row 2, column 3"),
    ('"@....@",\n  "@@@@@@",', '"@....",\n  "@@@@@@",', '"@....",', "row 3 has 5 characters"),
    ("[0.6, 1.1], [0.9, 1.1], [0.75, 1.4]", "[0, 1], [1, 1], [2, 1]", "[[hidden_obstacles]]#2", "collinear"),
    ("min = [2.1, 1.1]", "min = [2.5, 1.1]", "max = [2.4", "must exceed min"),
    ("resolution_m = 0.5", 'file = "m.map"', "[map]", "exactly one of 'file' and 'rows'"),
    ("name = ", "name = = ", "name = = ", "invalid TOML"),
    ('kind = "circle"', 'kind = "circle"\nkind = "box"', 'kind = "box"#1', "invalid TOML"),
]


def _refused(tmp_path: Path, text: str, marker: str, match: str) -> None:
    """Loading `text` fails with `match`, naming the line of `marker` ("needle" or "needle#n", the n-th)."""
    needle, _, nth = marker.partition("#")
    path = write(tmp_path / "bad.toml", text)
    with pytest.raises(MapFormatError, match=match) as exc:
        load_scenario(path)
    check(exc, path, line_of(text, needle, int(nth or 1)))


@pytest.mark.parametrize(("old", "new", "marker", "match"), SCENARIO_ERRORS)
def test_bad_scenarios(tmp_path: Path, old: str, new: str, marker: str, match: str) -> None:
    assert old in SCENARIO
    text = SCENARIO.replace(old, new, 1)
    _refused(tmp_path, text, marker, match)


LANES = """
[[lanes]]
name = "east"
min = [1.0, 1.0]
max = [2.0, 1.5]
direction = [2.0, 0.0]

[[lanes]]
name = "west"
min = [1.0, 1.5]
max = [2.0, 2.0]
direction = [-1.0, 0.0]
"""


def test_scenario_lanes(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path / "s.toml", SCENARIO + LANES))
    east, west = sc.lanes
    assert (east.name, east.box, east.direction) == ("east", (1.0, 1.0, 2.0, 1.5), (1.0, 0.0))
    assert west.direction == (-1.0, 0.0)
    assert load_scenario(write(tmp_path / "none.toml", SCENARIO)).lanes == ()


@pytest.mark.parametrize(
    ("old", "new", "marker", "match"),
    [
        ('name = "west"', 'name = "east"', 'name = "east"#2', r"lanes\[1\].name: duplicate lane name 'east'"),
        ("direction = [-1.0, 0.0]", "direction = [0.0, 0.0]", "[[lanes]]#2", "direction must not be zero"),
        ("max = [2.0, 2.0]", "max = [0.5, 2.0]", "[[lanes]]#2", "must exceed min"),
        ("direction = [2.0, 0.0]", "", "[[lanes]]#1", "missing required field `direction`"),
    ],
)
def test_bad_lanes(tmp_path: Path, old: str, new: str, marker: str, match: str) -> None:
    text = SCENARIO + LANES.replace(old, new, 1)
    _refused(tmp_path, text, marker, match)


PARKING = """
[[parking]]
name = "p"
first = [0.75, 0.75]
last = [2.25, 0.75]
count = 2

[[parking]]
name = "q"
first = [2.25, 1.75]
"""


def test_scenario_parking_rows(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path / "s.toml", SCENARIO + PARKING))
    assert [(s.name, s.position) for s in sc.parking] == [
        ("p-1", (0.75, 0.75)),
        ("p-2", (2.25, 0.75)),
        ("q-1", (2.25, 1.75)),
    ]
    assert load_scenario(write(tmp_path / "none.toml", SCENARIO)).parking == ()


@pytest.mark.parametrize(
    ("old", "new", "marker", "match"),
    [
        ("count = 2", "count = 0", "count = 0", r"parking\[0\]\.count: must be at least 1, got 0"),
        ("count = 2", "count = 3", "[[parking]]#1", r"parking spot p-2 at \(1.50, 0.75\) is 0.75 m from p-1"),
        ("last = [2.25, 0.75]\n", "", "count = 2", "a row of 2 spots needs 'last'"),
        ("first = [2.25, 1.75]", "first = [1.25, 1.25]", "first = [1.25", "parking spot q-1 .* blocked cell"),
        ("first = [2.25, 1.75]", "first = [1.25, 1.75]", "[[parking]]#2", "is 0.50 m from s1"),
        ('name = "q"', 'name = "p"', 'name = "p"#2', "parking spot 'p-1' repeats a station or spot name"),
    ],
)
def test_bad_parking(tmp_path: Path, old: str, new: str, marker: str, match: str) -> None:
    text = SCENARIO + PARKING.replace(old, new, 1)
    _refused(tmp_path, text, marker, match)


def test_scenario_missing_map_file(tmp_path: Path) -> None:
    path = write(tmp_path / "s.toml", 'name = "x"\n\n[map]\nfile = "nowhere.map"\n')
    with pytest.raises(MapFormatError, match="map file not found") as exc:
        load_scenario(path)
    check(exc, path, 4)
    path = write(tmp_path / "s.toml", 'name = "x"\n[map]\nfile = "x.png"\n')
    write(tmp_path / "x.png", b"")
    with pytest.raises(MapFormatError, match="unsupported map file type"):
        load_scenario(path)


# --- the project's scenarios ------------------------------------------------------------------


def test_warehouse_small_scenario() -> None:
    sc = load_scenario(SCENARIOS / "warehouse-small.toml")
    grid = sc.grid
    assert (grid.width, grid.height, grid.resolution_m) == (80, 48, 0.5)
    assert grid.size_m == (40.0, 24.0)
    blocked = grid.blocked()
    assert blocked[0].all() and blocked[-1].all() and blocked[:, 0].all() and blocked[:, -1].all()
    assert [r.robot_id for r in sc.robots] == ["r1", "r2", "r3", "r4"]
    assert all(r.goal is not None for r in sc.robots)
    assert 6 <= len(sc.stations) <= 8
    assert 2 <= len(sc.hidden_obstacles) <= 3
    # hidden obstacles stand in free space (aisles), not on shelves or walls
    walls = ObstacleSet(grid.obstacles())
    for ob in sc.hidden_obstacles:
        x0, y0, x1, y1 = ob.bounds()
        xs, ys = np.meshgrid(np.linspace(x0, x1, 15), np.linspace(y0, y1, 15))
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1)
        assert not walls.contains_any(pts[ob.contains(pts)]).any()
    # each shelf aisle (y 6.5-9, 10.5-13, 14.5-17) is at least 2 m wide
    for y0, y1 in ((6.5, 9.0), (10.5, 13.0), (14.5, 17.0)):
        rows = slice(int(y0 / 0.5), int(y1 / 0.5))
        assert y1 - y0 >= 2.0 and not blocked[rows, 1:62].any()


@settings(max_examples=200)
@given(st.integers(0, len(SCENARIO)), st.integers(0, 12), st.text("[]{}=,.\"'#\n -019abcxyz@", max_size=8))
def test_mutated_scenarios_give_a_scenario_or_a_map_format_error(
    tmp_path_factory: pytest.TempPathFactory, at: int, cut: int, insert: str
) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "s.toml"
    path.write_text(SCENARIO[:at] + insert + SCENARIO[at + cut :])
    try:
        load_scenario(path)
    except MapFormatError as err:
        assert err.path == path
        assert err.line is None or 1 <= err.line <= path.read_text().count("\n") + 1
