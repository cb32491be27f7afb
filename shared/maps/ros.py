"""Loader for ROS map_server occupancy maps: a YAML description plus a PGM image.

Semantics follow map_server (ROS 1 `image_loader.cpp`, Nav2 `map_io.cpp`): a pixel's occupancy is
p = (maxval - value) / maxval, or value / maxval when `negate` is 1. The image's first row is the top of
the map (largest y); the grid is flipped so that row 0 lies at `origin_y_m`.
"""

from __future__ import annotations

import difflib
import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from shared.maps.errors import MapFormatError
from shared.maps.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid

log = logging.getLogger(__name__)

MODES = ("trinary", "scale", "raw")
_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_KNOWN = (*_REQUIRED, "mode")
_TOKEN = re.compile(rb"\s*(?:#[^\n]*\n\s*)*([^\s#]+)")


def read_pgm(path: str | os.PathLike[str]) -> tuple[npt.NDArray[np.uint16], int]:
    """Read a binary (P5) or ASCII (P2) PGM image.

    Returns (pixels, maxval): pixels (H, W) uint16 in file order (row 0 is the image's top row) and
    maxval in 1..65535. Raises MapFormatError naming the file for anything malformed or truncated.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise MapFormatError(p, f"cannot read image: {exc.strerror or exc}") from exc
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise MapFormatError(p, f"not a PGM image (magic {magic!r}, expected b'P5' or b'P2')", line=1)
    pos = 2
    header: list[int] = []
    for name in ("width", "height", "maxval"):
        m = _TOKEN.match(data, pos)
        line = data[:pos].count(b"\n") + 1
        if m is None:
            raise MapFormatError(p, f"PGM header ends before {name}", line=line)
        token = m.group(1)
        if not token.isdigit():
            raise MapFormatError(p, f"PGM {name} must be a positive integer, got {token[:20]!r}", line=line)
        header.append(int(token))
        pos = m.end()
    width, height, maxval = header
    if width < 1 or height < 1:
        raise MapFormatError(p, f"PGM size must be positive, got {width} x {height}")
    if not 1 <= maxval <= 65535:
        raise MapFormatError(p, f"PGM maxval must be in 1..65535, got {maxval}")
    count = width * height
    if magic == b"P5":
        if pos >= len(data) or not data[pos : pos + 1].isspace():
            raise MapFormatError(p, "PGM header must end with one whitespace character before the pixels")
        raster = data[pos + 1 :]
        itemsize = 1 if maxval < 256 else 2
        if len(raster) < count * itemsize:
            raise MapFormatError(
                p,
                f"truncated PGM: {width} x {height} pixels need {count * itemsize} bytes, "
                f"found {len(raster)}",
            )
        dtype = np.dtype(np.uint8) if itemsize == 1 else np.dtype(">u2")
        pixels = np.frombuffer(raster, dtype=dtype, count=count).astype(np.uint16)
    else:
        body = re.sub(rb"#[^\n]*", b" ", data[pos:]).split()
        if len(body) < count:
            raise MapFormatError(p, f"truncated PGM: {width} x {height} pixels, found {len(body)} values")
        try:
            values = np.array([int(v) for v in body[:count]], dtype=np.int64)
        except ValueError:
            raise MapFormatError(p, "PGM pixel values must be non-negative integers") from None
        if (values < 0).any() or (values > 65535).any():
            raise MapFormatError(p, "PGM pixel values must lie in 0..65535")
        pixels = values.astype(np.uint16)
    if int(pixels.max()) > maxval:
        raise MapFormatError(p, f"PGM pixel value {int(pixels.max())} exceeds maxval {maxval}")
    return pixels.reshape(height, width), maxval


@dataclass(frozen=True)
class _Entry:
    value: Any
    line: int


def _read_yaml(path: Path) -> dict[str, _Entry]:
    """The top-level mapping of a YAML file, each value with the 1-based line of its key."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapFormatError(path, f"cannot read file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise MapFormatError(path, f"not UTF-8 text: {exc.reason}") from exc
    loader = yaml.SafeLoader(text)
    try:
        root = loader.get_single_node()
        if not isinstance(root, yaml.MappingNode):
            line = root.start_mark.line + 1 if root is not None else None
            raise MapFormatError(path, "expected a YAML mapping of map_server keys", line=line)
        entries: dict[str, _Entry] = {}
        for key_node, value_node in root.value:
            line = int(key_node.start_mark.line) + 1
            key = loader.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                raise MapFormatError(path, f"keys must be strings, got {key!r}", line=line)
            if key in entries:
                raise MapFormatError(
                    path, f"duplicate key '{key}' (first on line {entries[key].line})", line=line
                )
            entries[key] = _Entry(loader.construct_object(value_node, deep=True), line)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        raise MapFormatError(path, f"invalid YAML: {exc.problem or exc}", line=line) from exc
    except yaml.YAMLError as exc:
        raise MapFormatError(path, f"invalid YAML: {exc}") from exc
    finally:
        loader.dispose()
    return entries


def _number(path: Path, key: str, entry: _Entry) -> float:
    v = entry.value
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise MapFormatError(path, f"'{key}' must be a finite number, got {v!r}", line=entry.line)
    return float(v)


def _fraction(path: Path, key: str, entry: _Entry) -> float:
    v = _number(path, key, entry)
    if not 0.0 <= v <= 1.0:
        raise MapFormatError(path, f"'{key}' must lie in [0, 1], got {v}", line=entry.line)
    return v


def occupancy_from_pixels(
    pixels: npt.NDArray[np.uint16],
    maxval: int,
    *,
    mode: str = "trinary",
    negate: bool = False,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
) -> npt.NDArray[np.int8]:
    """(H, W) int8 occupancy from PGM pixels (H, W) by map_server's rules, in image row order.

    trinary: 100 where p > occupied_thresh, 0 where p < free_thresh, -1 between. scale: the same ends,
    and between them 1 + 98·(p - free) / (occupied - free) truncated to an integer (ROS 1), 1..99.
    raw: the pixel value itself (maxval - value with negate) where it lies in 0..100, else -1 (so 255,
    the usual "unknown" byte, reads as -1, as in Nav2).
    """
    values = pixels.astype(np.float64)
    if mode == "raw":
        raw = (maxval - values) if negate else values
        return np.where((raw >= 0) & (raw <= 100), raw, UNKNOWN).astype(np.int8)
    occ = values / maxval if negate else (maxval - values) / maxval
    out = np.full(pixels.shape, UNKNOWN, dtype=np.int8)
    if mode == "scale":
        span = occupied_thresh - free_thresh
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.clip((occ - free_thresh) / span, 0.0, 1.0) if span > 0 else np.zeros_like(occ)
        out[:] = (1 + np.trunc(98 * ratio)).astype(np.int8)
    elif mode != "trinary":
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    out[occ > occupied_thresh] = OCCUPIED
    out[occ < free_thresh] = FREE
    return out


def _check_keys(p: Path, entries: dict[str, _Entry]) -> None:
    """Refuse a near miss of a key we read and a missing required key; warn about other unknown keys."""
    for key, entry in entries.items():
        if key in _KNOWN:
            continue
        # Other tools add their own keys to map_server files: ignore those, but a near miss of a key we
        # read is a typo that would otherwise silently fall back to a default.
        near = difflib.get_close_matches(key, _KNOWN, n=1, cutoff=0.75)
        if near:
            raise MapFormatError(p, f"unknown key '{key}' (did you mean '{near[0]}'?)", line=entry.line)
        log.warning("%s:%d: ignoring unknown key '%s'", p, entry.line, key)
    for key in _REQUIRED:
        if key not in entries:
            raise MapFormatError(p, f"missing key '{key}'")


def _placement(p: Path, entries: dict[str, _Entry]) -> tuple[float, float, float]:
    """The map's resolution (> 0) and its origin's x and y (an unrotated origin only)."""
    resolution = _number(p, "resolution", entries["resolution"])
    if resolution <= 0:
        raise MapFormatError(
            p, f"'resolution' must be > 0, got {resolution}", line=entries["resolution"].line
        )
    origin = entries["origin"]
    if not (isinstance(origin.value, list) and len(origin.value) == 3):
        raise MapFormatError(p, f"'origin' must be [x, y, yaw], got {origin.value!r}", line=origin.line)
    ox, oy, yaw = (_number(p, "origin", _Entry(v, origin.line)) for v in origin.value)
    if yaw != 0.0:
        raise MapFormatError(p, f"rotated maps are not supported (origin yaw {yaw} rad)", line=origin.line)
    return resolution, ox, oy


def _pixel_rules(p: Path, entries: dict[str, _Entry]) -> tuple[bool, float, float, str]:
    """How pixels read as occupancy (`occupancy_from_pixels`): negate, occupied_thresh, free_thresh and
    the mode."""
    negate = entries["negate"]
    if negate.value not in (0, 1) or isinstance(negate.value, float):
        raise MapFormatError(p, f"'negate' must be 0 or 1, got {negate.value!r}", line=negate.line)
    occupied = _fraction(p, "occupied_thresh", entries["occupied_thresh"])
    free = _fraction(p, "free_thresh", entries["free_thresh"])
    if free > occupied:
        raise MapFormatError(
            p, f"free_thresh {free} exceeds occupied_thresh {occupied}", line=entries["free_thresh"].line
        )
    mode = "trinary"
    if "mode" in entries:
        mode_entry = entries["mode"]
        if mode_entry.value not in MODES:
            raise MapFormatError(
                p, f"'mode' must be one of {MODES}, got {mode_entry.value!r}", line=mode_entry.line
            )
        mode = str(mode_entry.value)
    return bool(negate.value), occupied, free, mode


def load_ros_map(yaml_path: str | os.PathLike[str]) -> OccupancyGrid:
    """Load a map_server map: the YAML at `yaml_path` and the PGM image it names (relative to the YAML's
    folder unless absolute). Returns a grid with the YAML's resolution and origin, row 0 at origin y.

    Raises MapFormatError with the YAML line for a missing, misspelt, duplicate or ill-typed key, a
    rotated origin (yaw != 0), or a missing image; image errors name the image file.
    """
    p = Path(yaml_path)
    entries = _read_yaml(p)
    _check_keys(p, entries)
    image = entries["image"]
    if not isinstance(image.value, str) or not image.value.strip():
        raise MapFormatError(p, f"'image' must be a file name, got {image.value!r}", line=image.line)
    resolution, ox, oy = _placement(p, entries)
    negate, occupied, free, mode = _pixel_rules(p, entries)
    image_path = Path(image.value)
    if not image_path.is_absolute():
        image_path = p.parent / image_path
    if not image_path.is_file():
        raise MapFormatError(p, f"image file not found: {image_path}", line=image.line)
    pixels, maxval = read_pgm(image_path)
    occ = occupancy_from_pixels(
        pixels, maxval, mode=mode, negate=negate, occupied_thresh=occupied, free_thresh=free
    )
    log.debug(
        "loaded %s (%s): %d x %d px at %g m", p, image_path.name, occ.shape[1], occ.shape[0], resolution
    )
    return OccupancyGrid(
        np.ascontiguousarray(occ[::-1]), resolution_m=resolution, origin_x_m=ox, origin_y_m=oy, name=p.stem
    )
