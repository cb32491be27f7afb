"""Reference paths for route tracking: dense polylines with arc length, and projection onto them.

Named test paths (straight line, S-curve, figure-8) and polylines read from a file. The tracker
projects the robot onto the path to get its centre (lateral) and heading deviation.
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from robot_agent import kernels

PATH_NAMES = ("straight", "s-curve", "figure-8")


class PathFileError(ValueError):
    """A polyline file could not be read; the message names the file and the line."""


@dataclass(frozen=True)
class Projection:
    """The robot's foot point on the path and its deviations from it."""

    s_m: float  # arc length of the foot point
    segment: int  # index of the segment holding the foot point
    lateral_dev_m: float  # signed, positive = robot left of the path
    path_heading_rad: float
    curvature_1pm: float  # signed curvature at the foot point, positive = turning left
    remaining_m: float  # arc length left to the end of the path


def wrap_angle(a: float) -> float:
    """Angle wrapped to (-π, π]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def _wrap_angles(a: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Element for element `wrap_angle`, bit for bit (the same fmod, sum and test)."""
    w = np.fmod(a + math.pi, 2.0 * math.pi)
    return np.asarray(np.where(w <= 0.0, w + 2.0 * math.pi, w) - math.pi, dtype=np.float64)


SMOOTH_SEGMENT_M = 0.25
"""Segments up to this long (a densified route's, a resampled path's) share their vertices' turns in
`ReferencePath.heading_at`; longer ones keep their own heading."""


class ReferencePath:
    """A polyline path. points: (N, 2) metres, consecutive duplicates removed."""

    def __init__(self, points: npt.ArrayLike, *, name: str = "path") -> None:
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"{name}: path points must be finite")
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError(f"{name}: a path needs at least two distinct points")
        self.name = name
        self.points = pts
        seg = np.diff(pts, axis=0)
        self._seg_len = np.linalg.norm(seg, axis=1)
        self._seg_dir = seg / self._seg_len[:, None]
        self._seg_heading = np.arctan2(seg[:, 1], seg[:, 0])
        self.s = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        # curvature per segment from the heading change at each vertex, spread over neighbouring segments
        dh = _wrap_angles(np.diff(self._seg_heading))
        vertex_k = np.zeros(len(pts))
        if len(dh):
            span = 0.5 * (self._seg_len[:-1] + self._seg_len[1:])
            vertex_k[1:-1] = dh / span
        self._seg_curv = 0.5 * (vertex_k[:-1] + vertex_k[1:])
        # half of each vertex's turn belongs to each segment it joins: the heading the feed-forward
        # turns the robot through, continuous across vertices (`heading_at`)
        half_in = np.concatenate([[0.0], 0.5 * dh])
        half_out = np.concatenate([0.5 * dh, [0.0]])
        long = self._seg_len > SMOOTH_SEGMENT_M  # a long segment keeps its own heading
        half_in[long], half_out[long] = 0.0, 0.0
        self._half_in: list[float] = half_in.tolist()
        self._half_out: list[float] = half_out.tolist()
        self._heading_list: list[float] = self._seg_heading.tolist()
        self._len_list: list[float] = self._seg_len.tolist()
        # the same numbers as Python lists: a lookup of one point is cheaper in plain Python than in numpy
        self._s_list: list[float] = self.s.tolist()
        self._points_list: list[list[float]] = pts.tolist()
        self._dir_list: list[list[float]] = self._seg_dir.tolist()
        self._length_m = float(self.s[-1])

    @property
    def length_m(self) -> float:
        return self._length_m

    @property
    def start_pose(self) -> tuple[float, float, float]:
        return float(self.points[0, 0]), float(self.points[0, 1]), float(self._seg_heading[0])

    def point_at(self, s_m: float) -> tuple[float, float]:
        """The point at arc length s (clamped to the path)."""
        s = min(max(float(s_m), 0.0), self._length_m)
        i = min(max(bisect.bisect_right(self._s_list, s) - 1, 0), len(self._dir_list) - 1)
        (px, py), (dx, dy) = self._points_list[i], self._dir_list[i]
        ds = s - self._s_list[i]
        return px + dx * ds, py + dy * ds

    def points_at(self, s_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(N, 2) the points at arc lengths `s_m` (N,), each clamped to the path (`point_at` for many)."""
        # np.minimum/np.maximum: np.clip's own overhead is several times theirs on short arrays
        s = np.minimum(np.maximum(np.asarray(s_m, dtype=np.float64).reshape(-1), 0.0), self._length_m)
        i = np.minimum(np.maximum(np.searchsorted(self.s, s, side="right") - 1, 0), len(self._seg_len) - 1)
        return np.asarray(self.points[i] + self._seg_dir[i] * (s - self.s[i])[:, None], dtype=np.float64)

    def curvature_ahead(self, lookahead_m: float) -> npt.NDArray[np.float64]:
        """(segments,) per segment, the largest |curvature| (1/m) of the segments that begin before its
        own end plus `lookahead_m`: the sharpest turn the robot meets from anywhere on it within that
        distance."""
        k = np.abs(self._seg_curv)
        n = len(k)
        ends = np.maximum(
            np.searchsorted(self.s[:-1], self.s[1:] + lookahead_m, side="left"), np.arange(1, n + 1)
        )
        out = k.copy()
        # the windows [i, ends[i]) are short (a few densified segments): one shifted maximum per offset
        for shift in range(1, int((ends - np.arange(n)).max())):
            inside = np.arange(n - shift) + shift < ends[: n - shift]
            out[: n - shift] = np.where(inside, np.maximum(out[: n - shift], k[shift:]), out[: n - shift])
        return out

    def heading_at(self, segment: int, s_m: float) -> float:
        """The heading of the bend-smoothed path at arc length `s_m` on `segment`: from halfway between
        the previous segment's heading and its own at its start, linearly to halfway between its own
        and the next one's at its end (segments up to SMOOTH_SEGMENT_M long; a longer one keeps its
        own). A robot that turns at the segment's curvature (`Projection.curvature_1pm`) keeps this
        heading; the polyline's own heading jumps at each vertex."""
        t = (s_m - self._s_list[segment]) / self._len_list[segment]
        t = min(max(t, 0.0), 1.0)
        return self._heading_list[segment] - self._half_in[segment] * (1.0 - t) + self._half_out[segment] * t

    def project(self, x: float, y: float, *, hint: int | None = None, window_m: float = 2.0) -> Projection:
        """Project (x, y) on the path: on every segment, or, given the last segment `hint`, on the
        segments within `window_m` of arc length around it.

        The window keeps the projection from jumping to another branch where the path crosses itself.
        """
        if hint is None:
            lo, hi = 0, len(self._seg_len)
        else:
            s0 = self._s_list[hint]
            lo = bisect.bisect_left(self._s_list, s0 - window_m)
            hi = bisect.bisect_right(self._s_list, s0 + window_m)
            lo = max(0, min(lo, hint))
            hi = min(len(self._seg_len), max(hi, hint + 1))
        i, t, dist2, cross = kernels.project_on_segments(
            self.points, self._seg_dir, self._seg_len, lo, hi, x, y
        )
        dist = math.sqrt(dist2)
        lateral = math.copysign(dist, cross) if dist > 0 else 0.0
        s = float(self.s[i] + t)
        return Projection(
            s_m=s,
            segment=i,
            lateral_dev_m=lateral,
            path_heading_rad=float(self._seg_heading[i]),
            curvature_1pm=float(self._seg_curv[i]),
            remaining_m=self.length_m - s,
        )


def _resample(points: npt.NDArray[np.float64], step_m: float) -> npt.NDArray[np.float64]:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, math.ceil(s[-1] / step_m) + 1)
    si = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(si, s, points[:, 0]), np.interp(si, s, points[:, 1])], axis=1)


def straight(length_m: float = 20.0, *, step_m: float = 0.05) -> ReferencePath:
    """A straight line along +x from the origin."""
    return ReferencePath(_resample(np.array([[0.0, 0.0], [length_m, 0.0]]), step_m), name="straight")


def s_curve(
    *, lead_m: float = 3.0, length_m: float = 8.0, offset_m: float = 2.5, step_m: float = 0.05
) -> ReferencePath:
    """A straight lead-in, an S (a lane change y = h·(1 − cos(πx/L))/2, smooth at both ends), a lead-out.

    Peak curvature (h/2)·(π/L)² (0.19 1/m, a 5.2 m radius, with the defaults), left then right.
    """
    xs = np.linspace(0.0, length_m, 2000)
    s_part = np.stack([lead_m + xs, offset_m * (1 - np.cos(math.pi * xs / length_m)) / 2], axis=1)
    pts = np.vstack([[0.0, 0.0], s_part, [2 * lead_m + length_m, offset_m]])
    return ReferencePath(_resample(pts, step_m), name="s-curve")


def figure_8(*, size_m: float = 4.0, step_m: float = 0.05) -> ReferencePath:
    """A lemniscate of Gerono x = a·sin t, y = a·sin t·cos t, once round, starting at the crossing."""
    t = np.linspace(0.0, 2 * math.pi, 4000)
    pts = np.stack([size_m * np.sin(t), size_m * np.sin(t) * np.cos(t)], axis=1)
    return ReferencePath(_resample(pts, step_m), name="figure-8")


def load_polyline(path: str | Path, *, step_m: float = 0.05) -> ReferencePath:
    """Read a polyline: JSON ([[x, y], ...]) or text with one `x,y` (or `x y`) per line, `#` comments."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise PathFileError(f"{p}: cannot read: {exc.strerror}") from exc
    pts: list[tuple[float, float]] = []
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise PathFileError(f"{p}:{exc.lineno}: invalid JSON: {exc.msg}") from exc
        if not isinstance(data, list):
            raise PathFileError(f"{p}: expected a JSON list of [x, y] pairs")
        for i, item in enumerate(data):
            if not (isinstance(item, list) and len(item) == 2 and all(_is_number(v) for v in item)):
                raise PathFileError(f"{p}: item {i} is not an [x, y] pair of numbers: {item!r}")
            pts.append((float(item[0]), float(item[1])))
    else:
        for lineno, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            fields = line.replace(",", " ").split()
            try:
                if len(fields) != 2:
                    raise ValueError
                x, y = float(fields[0]), float(fields[1])
            except ValueError:
                raise PathFileError(f"{p}:{lineno}: expected 'x,y', got {raw.strip()!r}") from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise PathFileError(f"{p}:{lineno}: coordinates must be finite")
            pts.append((x, y))
    if len(pts) < 2:
        raise PathFileError(f"{p}: a path needs at least two points, found {len(pts)}")
    try:
        return ReferencePath(_resample(np.array(pts), step_m), name=p.stem)
    except ValueError as exc:
        raise PathFileError(f"{p}: {exc}") from exc


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(float(v))


def named_path(name: str) -> ReferencePath:
    """One of PATH_NAMES, or a polyline file's path."""
    match name:
        case "straight":
            return straight()
        case "s-curve":
            return s_curve()
        case "figure-8":
            return figure_8()
        case _:
            return load_polyline(name)
