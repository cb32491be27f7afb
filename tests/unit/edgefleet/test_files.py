"""Malformed map, image and scenario files: each load fails with a MapFormatError naming the file and,
where one applies, the line; `edgefleet edge --scenario BAD` exits non-zero with that message."""

from __future__ import annotations

from pathlib import Path

import pytest

from edgefleet.cli import main
from shared.maps import MapFormatError
from shared.maps.scenario import load_scenario
from tests.support.scenario_files import GOOD_MAP, write_scenario

CASES = [
    # (map file name, its bytes, file the error must name, line or None, text in the message)
    ("trunc.map", GOOD_MAP[:-9].encode(), "trunc.map", None, "rows"),
    ("header.map", b"type octile\nheight x\nwidth 4\nmap\n", "header.map", 2, "integer"),
    ("binary.map", b"\xff\xfe\x00garbage", "binary.map", None, ""),
    ("bad.yaml", b"image: m.pgm\nresolution: [oops\n", "bad.yaml", None, "YAML"),
    (
        "nan.yaml",
        b"image: m.pgm\nresolution: .nan\norigin: [0, 0, 0]\nnegate: 0\n"
        b"occupied_thresh: 0.65\nfree_thresh: 0.2\n",
        "nan.yaml",
        2,
        "resolution",
    ),
]


@pytest.mark.parametrize(("name", "data", "culprit", "line", "text"), CASES, ids=[c[0] for c in CASES])
def test_a_scenario_over_a_malformed_map_names_the_map_file(
    tmp_path: Path, name: str, data: bytes, culprit: str, line: int | None, text: str
) -> None:
    path = write_scenario(tmp_path, name, data)
    with pytest.raises(MapFormatError) as err:
        load_scenario(path)
    assert err.value.path.name == culprit, str(err.value)
    if line is not None:
        assert err.value.line == line, str(err.value)
    assert text in str(err.value)


def test_a_truncated_pgm_names_the_image(tmp_path: Path) -> None:
    (tmp_path / "m.pgm").write_bytes(b"P5\n4 3\n255\n\x00\x00")  # 2 of 12 pixels
    path = write_scenario(
        tmp_path,
        "m.yaml",
        b"image: m.pgm\nresolution: 0.5\norigin: [0, 0, 0]\nnegate: 0\n"
        b"occupied_thresh: 0.65\nfree_thresh: 0.2\n",
    )
    with pytest.raises(MapFormatError, match="truncated PGM") as err:
        load_scenario(path)
    assert err.value.path.name == "m.pgm"


@pytest.mark.parametrize(
    ("old", "new", "line", "text"),
    [
        ('id = "r1"', 'idd = "r1"', 6, "idd"),  # a typo in a key
        ("resolution_m = 0.5", "resolution_m = 0.5.", 4, "invalid TOML"),  # a syntax error
        ("[0.75, 0.75, 0.0]", '["a", 0.75, 0.0]', 7, "start"),  # a wrong type
        ('id = "r1"', 'id = "r 1"', 6, "id"),  # an id that cannot go into a key
    ],
)
def test_toml_typos_name_the_file_and_line(tmp_path: Path, old: str, new: str, line: int, text: str) -> None:
    path = write_scenario(tmp_path, "m.map", GOOD_MAP.encode())
    path.write_text(path.read_text().replace(old, new))
    with pytest.raises(MapFormatError) as err:
        load_scenario(path)
    assert err.value.path == path and err.value.line == line, str(err.value)
    assert text in str(err.value)


def test_edge_cli_exits_non_zero_on_a_bad_scenario(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = write_scenario(tmp_path, "m.map", GOOD_MAP.encode())
    path.write_text(path.read_text().replace('id = "r1"', 'idd = "r1"'))
    assert main(["edge", "--scenario", str(path)]) == 2
    assert f"{path}:6" in caplog.text
    assert main(["edge", "--scenario", str(tmp_path / "missing.toml")]) == 2
