"""The safety distance, held on board: every tick the robot's forward speed is capped so that it never
drives into the gap it must keep from another robot.

The gap between two robots is the distance between their discs (centres less both radii). For each other
robot ahead (a bearing within ±90° of the heading) the part of the robot's speed that closes the gap,
v·cos β, may be at most (gap − `distance_m` − `buffer_m`·cos β) / `horizon_s`, and nothing once the gap
is that small. Each robot caps only its own approach, so two robots that both do close at most twice as
fast and stop `buffer_m` outside the safety distance when they meet head-on: the buffer covers what the
other robot did since its position was heard of (a pose at 10 Hz, a little network, 50 ms ticks: about
10 cm at 0.5 m/s; 15 cm, for a loaded host whose ticks slip), and shrinks with the closing part of the
speed (a robot passing beside another may come closer, slowly).
Moving away, sideways and turning on the spot are never capped: a disc that turns keeps its footprint.

While the path tracker drives, the turn rate is scaled with the speed so the robot keeps its path and
waits on it (a speed profile, not a detour). While the behaviours drive, a robot the cap slows turns
onto the tangent of the robot that binds it, on the side nearer its heading, where the cap lets it go
on: two robots that meet slide round each other instead of waiting nose to nose (`governed`).

The behaviours also see the other robots grown by the safety distance (`inflated_scan`): they keep their
usual clearance from what the scan shows, so they start to pass another robot early enough that the cap
seldom has to act.

Pure numpy on the rows the robot's link already keeps of the others, (M, 3) of (x_m, y_m, radius_m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """The gap kept from other robots (m), the margin outside it where the robot stops (m), and the time
    within which it may close what is left of the gap (s). distance_m = 0 turns the cap off."""

    distance_m: float = 0.3
    buffer_m: float = 0.15
    horizon_s: float = 1.0
    turn_gain: float = 2.0  # rad/s per rad of heading error, turning onto the tangent
    turn_rate_radps: float = 1.5
    slide_below: float = 0.9  # turn onto the tangent once the cap leaves less than this share of the speed

    def __post_init__(self) -> None:
        for name in ("distance_m", "buffer_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"safety {name} must be a finite number >= 0, got {value}")
        for name in ("horizon_s", "turn_gain", "turn_rate_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"safety {name} must be a positive number, got {value}")
        if not 0.0 < self.slide_below <= 1.0:
            raise ValueError(f"safety slide_below must be in (0, 1], got {self.slide_below}")


def safe_speed(
    v_mps: float,
    pose: tuple[float, float, float],
    radius_m: float,
    others: npt.ArrayLike,
    cfg: SafetyConfig,
) -> float:
    """The forward speed the robot at `pose` (x_m, y_m, heading_rad) with `radius_m` may drive, at most
    `v_mps`, given the other robots `others` (M, 3) rows of (x_m, y_m, radius_m)."""
    return _cap(v_mps, pose, radius_m, others, cfg)[0]


def _cap(
    v_mps: float,
    pose: tuple[float, float, float],
    radius_m: float,
    others: npt.ArrayLike,
    cfg: SafetyConfig,
) -> tuple[float, float | None]:
    """(the capped speed, the world bearing of the robot that binds it, None if none does)."""
    rows = np.asarray(others, dtype=np.float64).reshape(-1, 3)
    if v_mps <= 0.0 or cfg.distance_m <= 0.0 or not len(rows):
        return v_mps, None
    x, y, heading = pose
    dx, dy = rows[:, 0] - x, rows[:, 1] - y
    d = np.hypot(dx, dy)
    gap = d - radius_m - rows[:, 2]
    toward = (dx * math.cos(heading) + dy * math.sin(heading)) / np.maximum(d, 1e-9)  # cos β
    ahead = np.flatnonzero(toward > 1e-6)
    if not len(ahead):
        return v_mps, None
    # the buffer covers lag at the closing speed: a robot passing beside another needs little of it
    cos_b = toward[ahead]
    room = np.maximum(0.0, gap[ahead] - cfg.distance_m - cfg.buffer_m * cos_b) / cfg.horizon_s / cos_b
    k = int(np.argmin(room))
    if room[k] >= v_mps:
        return v_mps, None
    j = ahead[k]
    return float(room[k]), math.atan2(float(dy[j]), float(dx[j]))


def inflated_scan(
    pose: tuple[float, float, float],
    angles_rel_rad: FloatArray,
    ranges_m: FloatArray,
    others: npt.ArrayLike,
    inflate_m: float,
) -> FloatArray:
    """The scan as the robot's decisions see it: each beam ends where it meets another robot's disc grown
    by `inflate_m`, if that is nearer than what it hit (a beam that starts inside a grown disc and points
    into it ends at once). `others`: (M, 3) rows (x_m, y_m, radius_m). The behaviours, which keep their
    clearance from what the scan shows, so pass other robots `inflate_m` further off; the sightings are
    made from the scan itself."""
    rows = np.asarray(others, dtype=np.float64).reshape(-1, 3)
    if not len(rows) or inflate_m <= 0.0:
        return ranges_m
    x, y, heading = pose
    a = angles_rel_rad + heading
    ux, uy = np.cos(a)[:, None], np.sin(a)[:, None]  # (K, 1)
    cx, cy = (rows[:, 0] - x)[None, :], (rows[:, 1] - y)[None, :]  # (1, M)
    radius = (rows[:, 2] + inflate_m)[None, :]
    along = ux * cx + uy * cy  # (K, M): the beam's distance to the foot of the centre
    miss2 = cx**2 + cy**2 - along**2
    half = np.sqrt(np.maximum(0.0, radius**2 - miss2))
    inside = (cx**2 + cy**2 < radius**2) & (along > 0.0)  # within a grown disc: the beams into it end
    ahead = (miss2 <= radius**2) & (along - half >= 0.0)
    t = np.where(inside, 0.0, np.where(ahead, along - half, np.inf))
    out: FloatArray = np.minimum(ranges_m, t.min(axis=1))
    return out


def governed(
    v_mps: float,
    w_radps: float,
    *,
    tracking: bool,
    pose: tuple[float, float, float],
    radius_m: float,
    others: npt.ArrayLike,
    cfg: SafetyConfig,
) -> tuple[float, float]:
    """The twist (v, w) with the speed capped (`safe_speed`). `tracking`: the path tracker drives, and
    the turn rate scales with the speed (the module docstring). Otherwise, once the cap leaves less than
    `slide_below` of the speed, the robot turns towards the side of the robot that binds it nearer its
    own heading (a tangent to the gap it keeps), where the cap lets it go on: two robots that meet slide
    past each other instead of waiting nose to nose."""
    v, bearing = _cap(v_mps, pose, radius_m, others, cfg)
    if bearing is None:
        return v_mps, w_radps
    if tracking:
        return v, (w_radps * v / v_mps if v_mps > 0 else w_radps)
    if v >= cfg.slide_below * v_mps:
        return v, w_radps
    heading = pose[2]
    turns = [_wrap(bearing + side * math.pi / 2 - heading) for side in (1.0, -1.0)]
    turn = min(turns, key=abs)
    return v, max(-cfg.turn_rate_radps, min(cfg.turn_rate_radps, cfg.turn_gain * turn))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


__all__ = ["SafetyConfig", "governed", "inflated_scan", "safe_speed"]
