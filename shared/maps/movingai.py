"""Loaders for Moving AI Lab grid maps (`.map`) and their scenario files (`.scen`).

Format: Sturtevant, "Benchmarks for Grid-Based Pathfinding", IEEE TCIAIG 4(2), 2012. Row 0 of the file
becomes grid row 0 and y grows with the row index (docs/design.md, "Grid geometry"); a cell is 1 map unit.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from shared.maps.errors import MapFormatError
from shared.maps.grid import FREE, OCCUPIED, OccupancyGrid

log = logging.getLogger(__name__)

FREE_CHARS = ".GS"
"""Passable terrain: ground (`.`, `G`) and swamp (`S`)."""
BLOCKED_CHARS = "@OTW"
"""Impassable terrain: out of bounds (`@`, `O`), trees (`T`) and water (`W`)."""

_LOOKUP = np.full(256, -2, dtype=np.int8)  # -2 marks a character outside the format
for _ch in FREE_CHARS:
    _LOOKUP[ord(_ch)] = FREE
for _ch in BLOCKED_CHARS:
    _LOOKUP[ord(_ch)] = OCCUPIED


def read_text_lines(path: Path) -> list[str]:
    """The lines of an ASCII/UTF-8 text file (any line ending); MapFormatError when unreadable."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MapFormatError(path, f"cannot read file: {exc.strerror or exc}") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise MapFormatError(path, f"not UTF-8 text: {exc.reason}", line=line) from exc
    return text.splitlines()


def occupancy_from_rows(
    rows: Sequence[str], *, path: str | os.PathLike[str], lines: Sequence[int | None] | None = None
) -> npt.NDArray[np.int8]:
    """(H, W) int8 occupancy (0 free, 100 blocked) from H strings of W Moving AI characters, row 0 first.

    `lines` gives each row's 1-based line in `path` for error messages. Raises MapFormatError for a
    ragged row or an unknown character.
    """
    where = list(lines) if lines is not None else [None] * len(rows)
    if not rows:
        raise MapFormatError(path, "the map has no rows", line=where[0] if where else None)
    width = len(rows[0])
    if width == 0:
        raise MapFormatError(path, "map row 0 is empty", line=where[0])
    out = np.empty((len(rows), width), dtype=np.int8)
    for r, row in enumerate(rows):
        if len(row) != width:
            raise MapFormatError(
                path, f"map row {r} has {len(row)} characters, expected {width}", line=where[r]
            )
        try:
            codes = np.frombuffer(row.encode("ascii"), dtype=np.uint8)
        except UnicodeEncodeError as exc:
            raise MapFormatError(
                path,
                f"unknown map character {row[exc.start]!r} in row {r}, column {exc.start}",
                line=where[r],
            ) from exc
        values = _LOOKUP[codes]
        if (values == -2).any():
            col = int(np.argmax(values == -2))
            raise MapFormatError(
                path,
                f"unknown map character {row[col]!r} in row {r}, column {col} "
                f"(free: {FREE_CHARS!r}, blocked: {BLOCKED_CHARS!r})",
                line=where[r],
            )
        out[r] = values
    return out


def _header_int(path: Path, text: str, key: str, line: int) -> int:
    parts = text.split()
    if len(parts) != 2 or parts[0] != key:
        raise MapFormatError(path, f"expected '{key} <number>', got {text!r}", line=line)
    try:
        value = int(parts[1])
    except ValueError:
        raise MapFormatError(path, f"{key} must be an integer, got {parts[1]!r}", line=line) from None
    if value <= 0:
        raise MapFormatError(path, f"{key} must be positive, got {value}", line=line)
    return value


def load_movingai_map(path: str | os.PathLike[str]) -> OccupancyGrid:
    """Load a Moving AI `.map` file: a grid of resolution 1 and origin (0, 0), named after the file.

    Header: `type octile`, `height H`, `width W` (either order), `map`; then H rows of W characters.
    Raises MapFormatError (with the line) for a wrong header, row length, row count or character.
    """
    p = Path(path)
    lines = read_text_lines(p)
    if not lines or lines[0].split() != ["type", "octile"]:
        got = lines[0] if lines else "an empty file"
        raise MapFormatError(p, f"expected 'type octile' on the first line, got {got!r}", line=1)
    dims: dict[str, int] = {}
    i = 1
    while True:
        if i >= len(lines):
            raise MapFormatError(p, "the header has no 'map' line", line=i + 1)
        text = lines[i].strip()
        key = text.split()[0] if text else ""
        if text == "map":
            break
        if key not in ("height", "width") or key in dims:
            raise MapFormatError(p, f"expected 'height H', 'width W' or 'map', got {lines[i]!r}", line=i + 1)
        dims[key] = _header_int(p, text, key, i + 1)
        i += 1
    for key in ("height", "width"):
        if key not in dims:
            raise MapFormatError(p, f"the header has no '{key}' line before 'map'", line=i + 1)
    height, width = dims["height"], dims["width"]
    first = i + 1  # index of the first map row
    rows = lines[first : first + height]
    if len(rows) < height:
        raise MapFormatError(
            p, f"expected {height} map rows, the file ends after {len(rows)}", line=first + len(rows) + 1
        )
    for k, row in enumerate(rows):
        if len(row) != width:
            raise MapFormatError(
                p, f"map row {k} has {len(row)} characters, expected width {width}", line=first + k + 1
            )
    for k in range(first + height, len(lines)):
        if lines[k].strip():
            raise MapFormatError(p, f"text after the {height} map rows: {lines[k][:40]!r}", line=k + 1)
    occ = occupancy_from_rows(rows, path=p, lines=range(first + 1, first + height + 1))
    log.debug("loaded %s: %d x %d cells", p, width, height)
    return OccupancyGrid(occ, resolution_m=1.0, name=p.stem)


@dataclass(frozen=True)
class ScenProblem:
    """One start/goal problem of a Moving AI `.scen` file.

    start, goal: (col, row) cell indices; optimal_length: the 8-connected grid optimum in cells (not the
    any-angle optimum); line: the 1-based line in the file.
    """

    bucket: int
    map_name: str
    width: int
    height: int
    start: tuple[int, int]
    goal: tuple[int, int]
    optimal_length: float
    line: int

    @property
    def start_xy(self) -> tuple[float, float]:
        """The start cell's centre (col + 0.5, row + 0.5) in map units."""
        return (self.start[0] + 0.5, self.start[1] + 0.5)

    @property
    def goal_xy(self) -> tuple[float, float]:
        """The goal cell's centre (col + 0.5, row + 0.5) in map units."""
        return (self.goal[0] + 0.5, self.goal[1] + 0.5)


_SCEN_FIELDS = (
    "bucket",
    "map",
    "width",
    "height",
    "start_x",
    "start_y",
    "goal_x",
    "goal_y",
    "optimal_length",
)


def _parse_scen_line(p: Path, text: str, line: int) -> ScenProblem:
    fields = text.split("\t")
    if len(fields) != len(_SCEN_FIELDS):
        fields = text.split()
    if len(fields) != len(_SCEN_FIELDS):
        raise MapFormatError(
            p, f"expected {len(_SCEN_FIELDS)} fields ({' '.join(_SCEN_FIELDS)}), got {len(fields)}", line=line
        )
    ints: dict[str, int] = {}
    for name, value in zip(_SCEN_FIELDS, fields, strict=True):
        if name in ("map", "optimal_length"):
            continue
        try:
            ints[name] = int(value)
        except ValueError:
            raise MapFormatError(p, f"{name} must be an integer, got {value!r}", line=line) from None
    try:
        optimal = float(fields[-1])
    except ValueError:
        raise MapFormatError(p, f"optimal_length must be a number, got {fields[-1]!r}", line=line) from None
    if not (math.isfinite(optimal) and optimal >= 0):
        raise MapFormatError(p, f"optimal_length must be finite and >= 0, got {optimal}", line=line)
    width, height = ints["width"], ints["height"]
    if width <= 0 or height <= 0:
        raise MapFormatError(p, f"map size must be positive, got {width} x {height}", line=line)
    for kind in ("start", "goal"):
        x, y = ints[f"{kind}_x"], ints[f"{kind}_y"]
        if not (0 <= x < width and 0 <= y < height):
            raise MapFormatError(p, f"{kind} ({x}, {y}) lies outside the {width} x {height} map", line=line)
    return ScenProblem(
        bucket=ints["bucket"],
        map_name=fields[1].strip(),
        width=width,
        height=height,
        start=(ints["start_x"], ints["start_y"]),
        goal=(ints["goal_x"], ints["goal_y"]),
        optimal_length=optimal,
        line=line,
    )


def load_movingai_scen(path: str | os.PathLike[str]) -> list[ScenProblem]:
    """The problems of a Moving AI `.scen` file, in file order.

    The first line must be `version 1`; each further non-blank line holds the tab-separated fields
    bucket, map, width, height, start_x, start_y, goal_x, goal_y, optimal_length.
    Raises MapFormatError (with the line) for a bad header or field.
    """
    p = Path(path)
    lines = read_text_lines(p)
    header = lines[0].split() if lines else []
    try:
        version_ok = len(header) == 2 and header[0] == "version" and float(header[1]) == 1.0
    except ValueError:
        version_ok = False
    if not version_ok:
        got = lines[0] if lines else "an empty file"
        raise MapFormatError(p, f"expected 'version 1' on the first line, got {got!r}", line=1)
    problems = [_parse_scen_line(p, text, k + 1) for k, text in enumerate(lines) if k > 0 and text.strip()]
    log.debug("loaded %s: %d problems", p, len(problems))
    return problems
