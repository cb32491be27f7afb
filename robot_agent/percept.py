"""What the behaviours see each tick (`Percept`): the goal and the range scan in the robot frame.

Bearings are relative to the heading, in (-π, π], positive to the left; SI units throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robot_agent.kinematics import wrap_angle, wrap_angles

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False, kw_only=True)
class Percept:
    """What the robot knows this tick, in its own frame (bearings relative to the heading, left positive).

    obstacle_distance_m / obstacle_bearing_rad: the nearest obstacle point (inf / 0 when none).
    goal_distance_m / goal_bearing_rad: the goal.
    ranges_m, angles_rad: (K,) the full scan, optional; a beam with no hit has range inf.
    """

    goal_distance_m: float
    goal_bearing_rad: float
    obstacle_distance_m: float = math.inf
    obstacle_bearing_rad: float = 0.0
    ranges_m: FloatArray | None = None
    angles_rad: FloatArray | None = None


_WRAPPED: dict[int, tuple[FloatArray, FloatArray]] = {}  # id(read-only beam angles) -> (them, wrapped)


def _wrapped_beams(angles: FloatArray) -> FloatArray:
    """`wrap_angles(angles)`, remembered for a read-only array (a sensor's beam layout, the same every
    scan: computed once per sensor rather than once per tick); other arrays are wrapped afresh."""
    if angles.flags.writeable:
        return wrap_angles(angles)
    hit = _WRAPPED.get(id(angles))
    if hit is not None and hit[0] is angles:
        return hit[1]
    if len(_WRAPPED) >= 1024:
        _WRAPPED.clear()
    wrapped = wrap_angles(angles)
    wrapped.flags.writeable = False
    _WRAPPED[id(angles)] = (angles, wrapped)  # holds `angles`: its id cannot be reused while cached
    return wrapped


def percept_from_scan(
    ranges_m: npt.ArrayLike,
    angles_rel_rad: npt.ArrayLike,
    goal_xy: tuple[float, float],
    pose: tuple[float, float, float],
    *,
    max_range_m: float = math.inf,
) -> Percept:
    """A `Percept` from one range scan and the goal in the map frame.

    ranges_m, angles_rel_rad: (K,) beam ranges and angles relative to the heading; beams at or beyond
    max_range_m (or non-finite) count as no hit. pose: (x_m, y_m, theta_rad) of the robot in the map.
    """
    ranges = np.asarray(ranges_m, dtype=np.float64).reshape(-1).copy()
    beams = angles_rel_rad
    if not (isinstance(beams, np.ndarray) and beams.dtype == np.float64 and beams.ndim == 1):
        beams = np.asarray(beams, dtype=np.float64).reshape(-1)  # (a view would be a new object per call)
    angles = _wrapped_beams(beams)
    if ranges.shape != angles.shape:
        raise ValueError(f"ranges {ranges.shape} and angles {angles.shape} differ in shape")
    ranges[~np.isfinite(ranges) | (ranges >= max_range_m)] = math.inf
    x_m, y_m, theta_rad = pose
    dx, dy = goal_xy[0] - x_m, goal_xy[1] - y_m
    obstacle_distance_m, obstacle_bearing_rad = math.inf, 0.0
    if ranges.size and np.isfinite(ranges).any():
        i = int(np.argmin(ranges))
        obstacle_distance_m, obstacle_bearing_rad = float(ranges[i]), float(angles[i])
    return Percept(
        goal_distance_m=math.hypot(dx, dy),
        goal_bearing_rad=wrap_angle(math.atan2(dy, dx) - theta_rad),
        obstacle_distance_m=obstacle_distance_m,
        obstacle_bearing_rad=obstacle_bearing_rad,
        ranges_m=ranges,
        angles_rad=angles,
    )


def obstacle_points(percept: Percept) -> tuple[FloatArray, FloatArray]:
    """(P,) distances and (P,) bearings of every obstacle point the percept holds (the scan, else the
    nearest obstacle)."""
    if percept.ranges_m is not None and percept.angles_rad is not None:
        d = np.asarray(percept.ranges_m, dtype=np.float64).reshape(-1)
        phi = np.asarray(percept.angles_rad, dtype=np.float64).reshape(-1)
        hit = np.isfinite(d)
        return d[hit], wrap_angles(phi[hit])
    if math.isfinite(percept.obstacle_distance_m):
        return np.array([percept.obstacle_distance_m]), np.array([wrap_angle(percept.obstacle_bearing_rad)])
    return np.empty(0), np.empty(0)
