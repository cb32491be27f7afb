"""Route tracking: deviations from the current path segment, the fuzzy controller, off-track recovery.

The tracker turns a pose into a wheel command every control tick. On track it runs the method's fuzzy
controller on (angle deviation, centre deviation); beyond ±10° or ±100 mm (the method's off-track
thresholds) it switches to a recovery that steers onto a point ahead on the path, and hands back to the
fuzzy controller once both deviations are well inside the thresholds again (hysteresis).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

from robot_agent.control.fuzzy import FastFuzzyController, FuzzyConfig
from robot_agent.kinematics import DiffDriveParams
from robot_agent.paths import Projection, ReferencePath, wrap_angle

TrackMode = Literal["tracking", "recovering", "arrived"]


@dataclass(frozen=True)
class TrackerConfig:
    """Tuning of the path tracker. Thresholds are the method's off-track limits."""

    speed_mps: float = 0.5
    angle_threshold_rad: float = math.radians(10.0)
    centre_threshold_m: float = 0.100
    # back on track once the heading deviation is within 90 % of its threshold (9°) and the centre
    # deviation within 25 % of its threshold (2.5 cm): handed back at up to 9 cm, the fuzzy controller
    # overshot to 4.5 cm (edgefleet bench bends, departures)
    rejoin_fraction: float = 0.9
    rejoin_lateral_fraction: float = 0.25
    recovery_lookahead_m: float = 0.5  # 1 m converged too slowly for the 2.5 cm hand-back on curves
    recovery_speed_mps: float = 0.3
    recovery_heading_gain: float = 6.0  # rad/s of turn per rad of bearing error
    goal_tolerance_m: float = 0.05
    approach_gain: float = 1.0  # slow down within the last metres: v <= gain · remaining
    min_speed_mps: float = 0.05
    curvature_feedforward: bool = True  # ω_ff = κ·v, the path's own turn rate
    # the heading deviation against the heading the feed-forward turns through (ReferencePath.heading_at),
    # not the polyline's, which jumps at each vertex while the feed-forward turns across it
    smooth_bends: bool = True
    # into a sharp bend the speed is capped so that the feed-forward's turn, v·κ, needs at most this share
    # of the wheels' speed limit (the rest is left to the fuzzy controller's corrections): a 90° vertex of
    # a route densified to 0.1 m asks for κ ≈ 7.9 1/m, which at 0.5 m/s drives the outer wheel past its
    # limit; the sharpest bend within `bend_lookahead_m` ahead counts (0: no cap)
    bend_wheel_share: float = 0.7
    bend_lookahead_m: float = 0.3


@dataclass(frozen=True)
class TrackCommand:
    """One control decision: the commanded twist, the mode, the deviations it acted on."""

    v_mps: float
    w_radps: float
    mode: TrackMode
    projection: Projection
    heading_dev_rad: float
    wheel_diff_mps: float  # the fuzzy controller's output Δ = v_right − v_left (0 when not tracking)
    decision_ns: int  # wall time this decision took


class PathTracker:
    """Tracks one ReferencePath. Keep one per route; it remembers its place on the path."""

    def __init__(
        self,
        path: ReferencePath,
        *,
        params: DiffDriveParams | None = None,
        config: TrackerConfig | None = None,
        fuzzy: FastFuzzyController | None = None,
    ) -> None:
        self.path = path
        self.params = params or DiffDriveParams()
        self.config = config or TrackerConfig()
        self.fuzzy = fuzzy or FastFuzzyController(FuzzyConfig())
        self._segment = 0  # a route is driven from its start: search near it first
        self.mode: TrackMode = "recovering"
        self._bend_speed: list[float] | None = None
        if self.config.bend_wheel_share > 0:
            # v·(1 + κ·l/2) ≤ share · wheel limit: the outer wheel of the feed-forward's turn
            kappa = path.curvature_ahead(self.config.bend_lookahead_m)
            limit = self.config.bend_wheel_share * self.params.max_speed_mps
            self._bend_speed = (limit / (1.0 + kappa * self.params.axle_length_m / 2)).tolist()

    def off_track(
        self, heading_dev_rad: float, lateral_dev_m: float, *, scale: float = 1.0, lateral_scale: float = 1.0
    ) -> bool:
        cfg = self.config
        return (
            abs(heading_dev_rad) > cfg.angle_threshold_rad * scale
            or abs(lateral_dev_m) > cfg.centre_threshold_m * lateral_scale
        )

    def step(self, x_m: float, y_m: float, heading_rad: float) -> TrackCommand:
        """The twist to command now, for the robot at (x, y, heading) in the path's frame."""
        t0 = time.perf_counter_ns()
        cfg = self.config
        proj = self.path.project(x_m, y_m, hint=self._segment)
        self._segment = proj.segment
        path_heading = (
            self.path.heading_at(proj.segment, proj.s_m) if cfg.smooth_bends else proj.path_heading_rad
        )
        heading_dev = wrap_angle(heading_rad - path_heading)
        if proj.remaining_m <= cfg.goal_tolerance_m or self.mode == "arrived":
            self.mode = "arrived"
            return TrackCommand(0.0, 0.0, "arrived", proj, heading_dev, 0.0, time.perf_counter_ns() - t0)

        if self.mode == "tracking" and self.off_track(heading_dev, proj.lateral_dev_m):
            self.mode = "recovering"
        elif self.mode == "recovering" and not self.off_track(
            heading_dev,
            proj.lateral_dev_m,
            scale=cfg.rejoin_fraction,
            lateral_scale=cfg.rejoin_lateral_fraction,
        ):
            self.mode = "tracking"

        v_ref = min(cfg.speed_mps, max(cfg.min_speed_mps, cfg.approach_gain * proj.remaining_m))
        if self._bend_speed is not None:
            v_ref = min(v_ref, max(cfg.min_speed_mps, self._bend_speed[proj.segment]))
        diff = 0.0
        if self.mode == "tracking":
            diff = self.fuzzy.decide(heading_dev, proj.lateral_dev_m)
            # Δ = v_r − v_l = ω·l  →  ω = Δ / l (kinematics (3) with wheel speeds)
            w = diff / self.params.axle_length_m
            if cfg.curvature_feedforward:
                w += proj.curvature_1pm * v_ref
            v = v_ref
        else:
            # recovery: head for a point ahead on the path (target approaching onto the path)
            tx, ty = self.path.point_at(proj.s_m + cfg.recovery_lookahead_m)
            bearing = wrap_angle(math.atan2(ty - y_m, tx - x_m) - heading_rad)
            w = cfg.recovery_heading_gain * bearing
            v = min(v_ref, cfg.recovery_speed_mps) * max(0.0, math.cos(bearing))
        return TrackCommand(v, w, self.mode, proj, heading_dev, diff, time.perf_counter_ns() - t0)
