"""Which range-sensor evidence a robot sends to the edge, and when: new evidence only, rate-limited.

A hit is new evidence when neither the static map nor a known robot explains it (the edge already has
the map, and robots are tracked from their poses) and its small cell was not reported in the last
`hit_refresh_s` (a re-report confirms it against the edge's decay). Scans are examined, and messages
go out, at most `max_rate_hz` (the scans in between add little: the sensor sees the same surfaces from
nearly the same place, and skipping them keeps a big fleet's control loops cheap). Free-space
evidence (what lets the edge clear an obstacle that was removed) goes out when the robot has moved or
turned enough since the last free-space report, or at a low keep-alive rate. Both are subsampled to
keep payloads small.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robot_agent import kernels
from shared.maps.grid import OccupancyGrid
from shared.messages import Sightings

FloatArray = npt.NDArray[np.float64]

_MM = 3  # decimals of a metre kept on the wire


@dataclass(frozen=True, kw_only=True)
class EvidenceConfig:
    """Rates in Hz, distances in metres, angles in radians."""

    max_rate_hz: float = 4.0  # at most this many sightings messages per second
    free_move_m: float = 0.5  # free space is reported after moving this far ...
    free_turn_rad: float = 0.5  # ... or turning this much ...
    free_keepalive_s: float = 2.0  # ... or at least this often
    free_stride: int = 4  # every n-th beam goes into the free-space report
    max_hits: int = 48  # new hits beyond this many are subsampled evenly
    hit_cell_m: float = 0.2  # hits are de-duplicated on cells of this size ...
    hit_refresh_s: float = 2.0  # ... and a cell is reported again after this long
    map_probe_m: tuple[float, ...] = (0.03, 0.08)  # a hit this far beyond the surface in a blocked cell: map
    map_ring_m: float = 0.05  # ... or this close to one in any of 8 directions (a corner seen at a slant)
    robot_margin_m: float = 0.15  # a hit within a known robot's radius plus this: that robot
    free_backoff_m: float = 0.15  # a beam that hit the map is free up to this short of its hit


class EvidenceFilter:
    """Turns scans into `Sightings` with new evidence, or None when nothing is due."""

    def __init__(
        self,
        robot_id: str,
        grid: OccupancyGrid,
        config: EvidenceConfig | None = None,
        *,
        run_ns: int | None = None,
    ) -> None:
        """`run_ns`: this run's id in every Sightings (default: the wall clock now)."""
        self.robot_id = robot_id
        self.run_ns = time.time_ns() if run_ns is None else run_ns
        self.grid = grid
        self._blocked = grid.blocked()
        self.config = config or EvidenceConfig()
        self.seq = 0
        self._last_examined_ns: int | None = None
        self._last_free: tuple[int, float, float, float] | None = None  # (stamp_ns, x, y, theta)
        self._reported: dict[tuple[int, int], int] = {}  # hit cell -> when it was last reported (ns)
        ring = [(math.cos(a), math.sin(a)) for a in np.arange(8) * (math.pi / 4)]
        self._ring = self.config.map_ring_m * np.array(ring)
        self._along = np.asarray(self.config.map_probe_m, dtype=np.float64)

    def explained_by_map(self, points: FloatArray, directions: FloatArray) -> npt.NDArray[np.bool_]:
        """(P,) whether each hit point (P, 2) lies on a map obstacle: probed a little beyond the surface
        along its beam's unit direction (P, 2), or a little around it (`map_ring_m`), it falls in a
        blocked cell or outside the map (`kernels.on_blocked_cells`)."""
        g = self.grid
        return kernels.on_blocked_cells(
            points,
            directions,
            self._along,
            self._ring,
            self._blocked,
            g.origin_x_m,
            g.origin_y_m,
            g.resolution_m,
        )

    def update(
        self,
        now_ns: int,
        pose: tuple[float, float, float],
        angles_rel_rad: FloatArray,
        ranges_m: FloatArray,
        *,
        max_range_m: float,
        robots: npt.ArrayLike,
    ) -> Sightings | None:
        """The sightings to send for this scan, or None. robots: (x_m, y_m, radius_m) of known others,
        (R, 3) rows or a list of triples."""
        cfg = self.config
        last = self._last_examined_ns
        if last is not None and now_ns - last < 1e9 / cfg.max_rate_hz:
            return None
        self._last_examined_ns = now_ns
        x, y, theta = pose
        angles = angles_rel_rad + theta
        dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        hit = np.isfinite(ranges_m) & (ranges_m < max_range_m)
        r_end = np.where(hit, ranges_m, max_range_m)
        ends = np.array([x, y]) + r_end[:, None] * dirs
        on_map = np.zeros(len(hit), dtype=bool)
        on_map[hit] = self.explained_by_map(ends[hit], dirs[hit])
        on_robot = hit & _near_robots(ends, robots, cfg.robot_margin_m)
        new_hits = self._unreported(now_ns, ends, np.flatnonzero(hit & ~on_map & ~on_robot))
        if len(new_hits) > cfg.max_hits:
            new_hits = new_hits[np.linspace(0, len(new_hits) - 1, cfg.max_hits).round().astype(int)]

        free_due = self._free_due(now_ns, x, y, theta)
        if not len(new_hits) and not free_due:
            return None
        free_ends: list[tuple[float, float]] = []
        if free_due:
            stride = np.arange(0, len(ranges_m), max(1, cfg.free_stride))
            free_beams = stride[~hit[stride]]
            backed = stride[on_map[stride] & (ranges_m[stride] > 2.0 * cfg.free_backoff_m)]
            free_pts = np.concatenate(
                [ends[free_beams], ends[backed] - cfg.free_backoff_m * dirs[backed]], axis=0
            )
            free_ends = _rounded(free_pts)
            self._last_free = (now_ns, x, y, theta)
        self.seq += 1
        return Sightings(
            robot_id=self.robot_id,
            seq=self.seq,
            stamp_ns=now_ns,
            origin_x_m=round(float(x), _MM),
            origin_y_m=round(float(y), _MM),
            hits=_rounded(ends[new_hits]),
            free_ends=free_ends,
            run_ns=self.run_ns,
        )

    def _unreported(
        self, now_ns: int, ends: FloatArray, candidates: npt.NDArray[np.intp]
    ) -> npt.NDArray[np.intp]:
        """The candidate beams whose hit cell was not reported within `hit_refresh_s`; marks them."""
        cfg = self.config
        refresh_ns = cfg.hit_refresh_s * 1e9
        for cell in [c for c, t in self._reported.items() if now_ns - t >= refresh_ns]:
            del self._reported[cell]
        keep: list[int] = []
        fresh: set[tuple[int, int]] = set()
        for i in candidates:
            cell = (math.floor(ends[i, 0] / cfg.hit_cell_m), math.floor(ends[i, 1] / cfg.hit_cell_m))
            # a neighbour counts too: range noise moves a hit across cell borders from scan to scan
            near = [(cell[0] + dc, cell[1] + dr) for dc in (-1, 0, 1) for dr in (-1, 0, 1)]
            if cell not in fresh and any(c in self._reported for c in near):
                continue
            fresh.add(cell)
            keep.append(int(i))
        for cell in fresh:
            self._reported[cell] = now_ns
        return np.asarray(keep, dtype=np.intp)

    def _free_due(self, now_ns: int, x: float, y: float, theta: float) -> bool:
        if self._last_free is None:
            return True
        cfg = self.config
        stamp_ns, x0, y0, theta0 = self._last_free
        turned = abs(math.remainder(theta - theta0, 2.0 * math.pi))
        return (
            now_ns - stamp_ns >= cfg.free_keepalive_s * 1e9
            or math.hypot(x - x0, y - y0) >= cfg.free_move_m
            or turned >= cfg.free_turn_rad
        )


def _near_robots(points: FloatArray, robots: npt.ArrayLike, margin_m: float) -> npt.NDArray[np.bool_]:
    """(P,) whether each point (P, 2) lies within radius + margin of one of the robots (R, 3)."""
    r = np.asarray(robots, dtype=np.float64).reshape(-1, 3)
    if not len(r) or not len(points):
        return np.zeros(len(points), dtype=bool)
    d = np.hypot(points[:, None, 0] - r[None, :, 0], points[:, None, 1] - r[None, :, 1])
    return np.asarray((d <= r[None, :, 2] + margin_m).any(axis=1), dtype=bool)


def _rounded(points: FloatArray) -> list[tuple[float, float]]:
    pts = np.round(np.asarray(points, dtype=np.float64).reshape(-1, 2), _MM)
    return [(float(px), float(py)) for px, py in pts]


__all__ = ["EvidenceConfig", "EvidenceFilter"]
