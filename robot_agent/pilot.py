"""Drives one released route part: the fuzzy path tracker on a clear path, the reactive behaviours round
an obstacle the route does not know, and behaviours alone when the lease has run out.

Each tick it turns the pose and one range scan into a twist and a robot mode. While the route is leased
the `PathTracker` is in charge; when the scan shows something on the path ahead (or right in front of
the robot) the `BehaviourArbiter` takes over, heading for a point on the path beyond the blockage,
and hands back once the path ahead is clear. After the lease ends (`finish_with_behaviours`) the
behaviours follow a point that runs ahead along the remaining released path to its end.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robot_agent.behaviours import BehaviourArbiter, BehaviourCommand, BehaviourConfig, percept_from_scan
from robot_agent.control.fuzzy import FastFuzzyController
from robot_agent.control.tracking import PathTracker, TrackerConfig
from robot_agent.kinematics import DiffDriveParams
from robot_agent.paths import Projection, ReferencePath
from shared.geometry.primitives import point_segment_distance
from shared.messages import RobotMode

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class PilotConfig:
    """Tuning of the hand-over between tracker and behaviours (metres, seconds)."""

    path_clearance_m: float = 0.30  # a hit this close to the path ahead blocks it (robot radius + margin)
    lookahead_m: float = 2.0  # how far along the path ahead blockages are looked for
    sample_step_m: float = 0.1  # spacing of the path samples checked against the scan
    front_guard_m: float = 0.45  # a hit this close in front of the robot hands over to the behaviours
    front_half_width_m: float = 0.28
    beyond_blockage_m: float = 0.8  # the behaviours aim this far past the last blocked path sample
    carrot_m: float = 1.0  # after the lease: the behaviours aim this far ahead along the path
    min_avoid_s: float = 0.5  # stay with the behaviours at least this long (no chattering)
    settle_band_m: float = 0.02  # deviations count towards max_lateral_dev_m once within this band
    arrive_radius_m: float = 0.3  # the tracker's arrival counts only this close to the path's end
    # a new route joined where the robot is (`join_route`): looked for within this much of its start,
    # taken when the robot is within this much of it (0: routes are driven from their first point)
    join_window_m: float = 1.5
    join_lateral_m: float = 0.10


@dataclass(frozen=True)
class PilotCommand:
    """The twist to drive, the robot mode it implies, and where the robot is on the released path.

    done: the end of the released path is reached (the robot stops). lateral_dev_m: the deviation the
    tracker acted on while tracking after settling, else None. s_m: arc length of the foot point.
    segment: the path segment the foot point is on.
    """

    v_mps: float
    w_radps: float
    mode: RobotMode
    done: bool
    s_m: float = 0.0
    segment: int = 0
    lateral_dev_m: float | None = None


def _stop(mode: RobotMode, *, done: bool, s_m: float = 0.0, segment: int = 0) -> PilotCommand:
    return PilotCommand(0.0, 0.0, mode, done, s_m, segment)


def _behaviour_mode(cmd: BehaviourCommand) -> RobotMode:
    return "approaching" if cmd.name == "approach" else "avoiding"


class Pilot:
    """One released route part at a time; `set_path` starts a new one, `clear` drops it."""

    def __init__(
        self,
        *,
        params: DiffDriveParams | None = None,
        cruise_speed_mps: float = 0.5,
        config: PilotConfig | None = None,
        behaviours: BehaviourConfig | None = None,
    ) -> None:
        self.params = params or DiffDriveParams()
        self.config = config or PilotConfig()
        self.tracker_config = TrackerConfig(speed_mps=cruise_speed_mps)
        self._fuzzy = FastFuzzyController()  # one per pilot, shared by the trackers of its routes
        self.arbiter = BehaviourArbiter(behaviours or BehaviourConfig(v_max_mps=cruise_speed_mps))
        self.path: ReferencePath | None = None
        self._target: tuple[float, float] | None = None  # a single released point: no path to track
        self._tracker: PathTracker | None = None
        self.behaviours_only = False
        self._avoid_until_s = -math.inf
        self._avoiding = False
        self._settled = False
        self._segment = 0
        self._dense_to_route: npt.NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._s_offset = 0.0  # the route's arc length where a joined path begins

    def set_path(self, points: list[tuple[float, float]], *, here: tuple[float, float] | None = None) -> None:
        """Drive these map-frame points (m) from now on, with the tracker; fewer than two distinct
        points are approached with the behaviours (none: done at once). With the robot's position
        `here`, the route is joined where the robot is (`join_route`); the segments and arc lengths the
        commands report stay the route's own."""
        self.clear()
        first_segment, self._s_offset = 0, 0.0
        if here is not None and self.config.join_lateral_m > 0:
            joined = join_route(points, here, self.config.join_window_m, self.config.join_lateral_m)
            if joined is not None:
                points, first_segment, self._s_offset = joined
        try:
            dense, to_route = densify(points, self.config.sample_step_m)
            self._dense_to_route = to_route + first_segment
            self.path = ReferencePath(dense, name="route")
        except ValueError:
            self._target = points[0] if points else None
            return
        self._tracker = PathTracker(
            self.path, params=self.params, config=self.tracker_config, fuzzy=self._fuzzy
        )

    def clear(self) -> None:
        self.path, self._target, self._tracker = None, None, None
        self.behaviours_only = False
        self._avoiding = False
        self._settled = False
        self._segment = 0
        self._dense_to_route = np.zeros(0, dtype=np.intp)
        self._s_offset = 0.0
        self.arbiter.reset()

    def _route_place(self, proj: Projection) -> tuple[float, int]:
        """(arc length along the route, the route's segment) of a foot point on the driven path: a
        joined path begins `_s_offset` into the route."""
        return self._s_offset + proj.s_m, self._route_segment(proj.segment)

    def _route_segment(self, dense_segment: int) -> int:
        """The route's segment (waypoint i to i + 1) that a segment of the densified path lies on."""
        if not len(self._dense_to_route):
            return 0
        return int(self._dense_to_route[min(dense_segment, len(self._dense_to_route) - 1)])

    def finish_with_behaviours(self) -> None:
        """The lease ran out: drive the rest of the released path with the behaviours only."""
        self.behaviours_only = True

    @property
    def active(self) -> bool:
        return self.path is not None or self._target is not None

    def step(
        self,
        pose: tuple[float, float, float],
        angles_rel_rad: FloatArray,
        ranges_m: FloatArray,
        *,
        max_range_m: float,
        time_s: float,
    ) -> PilotCommand:
        """This tick's command for the robot at `pose` (x_m, y_m, theta_rad) with scan (K,) beams."""
        x, y, theta = pose
        if self.path is None or self._tracker is None:
            if self._target is None:
                return _stop("holding", done=True)
            return self._behave(self._target, pose, angles_rel_rad, ranges_m, max_range_m, final=True)

        if self.behaviours_only:
            proj = self.path.project(x, y, hint=self._segment)
            self._segment = proj.segment
            end = self.path.point_at(self.path.length_m)
            final = proj.remaining_m <= self.config.carrot_m
            goal = end if final else self.path.point_at(proj.s_m + self.config.carrot_m)
            return self._behave(goal, pose, angles_rel_rad, ranges_m, max_range_m, final=final, proj=proj)

        # The tracker steps every tick, also while the behaviours drive, so its place on the path
        # (a windowed projection) follows the robot.
        cmd = self._tracker.step(x, y, theta)
        proj = cmd.projection
        self._segment = proj.segment
        hits = _hit_points(pose, angles_rel_rad, ranges_m, max_range_m)
        blocked_s = self.blocked_until(proj.s_m, hits)
        if blocked_s is not None or _front_blocked(pose, hits, self.config):
            self._avoiding = True
            self._avoid_until_s = time_s + self.config.min_avoid_s
        elif self._avoiding and time_s >= self._avoid_until_s:
            self._avoiding = False
            self._settled = False
            self.arbiter.reset()
        end = self.path.point_at(self.path.length_m)
        if cmd.mode == "arrived" and not self._avoiding:
            if math.hypot(end[0] - x, end[1] - y) <= self.config.arrive_radius_m:
                s_m, segment = self._route_place(proj)
                return _stop("tracking", done=True, s_m=s_m, segment=segment)
            # the foot point reached the end while the robot was off the path: finish on behaviours
            return self._behave(end, pose, angles_rel_rad, ranges_m, max_range_m, final=True, proj=proj)
        if self._avoiding:
            s_goal = (blocked_s if blocked_s is not None else proj.s_m) + self.config.beyond_blockage_m
            final = s_goal >= self.path.length_m
            goal = end if final else self.path.point_at(s_goal)
            return self._behave(goal, pose, angles_rel_rad, ranges_m, max_range_m, final=final, proj=proj)

        deviation: float | None = None
        if cmd.mode == "tracking":
            self._settled = self._settled or abs(proj.lateral_dev_m) <= self.config.settle_band_m
            deviation = proj.lateral_dev_m if self._settled else None
        return PilotCommand(cmd.v_mps, cmd.w_radps, cmd.mode, False, *self._route_place(proj), deviation)

    def _behave(
        self,
        goal: tuple[float, float],
        pose: tuple[float, float, float],
        angles_rel_rad: FloatArray,
        ranges_m: FloatArray,
        max_range_m: float,
        *,
        final: bool,
        proj: Projection | None = None,
    ) -> PilotCommand:
        s_m, segment = self._route_place(proj) if proj is not None else (0.0, 0)
        percept = percept_from_scan(ranges_m, angles_rel_rad, goal, pose, max_range_m=max_range_m)
        cmd = self.arbiter.step(percept)
        if cmd.name == "arrived":
            if final:
                return _stop("approaching", done=True, s_m=s_m, segment=segment)
            # an intermediate aim point reached: keep rolling towards the path (the next tick moves it)
            return PilotCommand(0.0, 0.0, "approaching", False, s_m, segment)
        return PilotCommand(cmd.v_mps, cmd.w_radps, _behaviour_mode(cmd), False, s_m, segment)

    def blocked_until(self, s_m: float, hits: FloatArray) -> float | None:
        """Arc length of the farthest path sample within `lookahead_m` ahead of s_m that lies within
        `path_clearance_m` of a hit (None when the path ahead is clear). hits: (P, 2) metres. Needs a
        path (`set_path`)."""
        assert self.path is not None
        if not len(hits):
            return None
        cfg = self.config
        s_end = min(s_m + cfg.lookahead_m, self.path.length_m)
        samples_s = np.arange(s_m, s_end + 1e-9, cfg.sample_step_m)
        if not len(samples_s):
            return None
        pts = self.path.points_at(samples_s)
        # only hits within the clearance of the samples' bounding box can be near a sample (a hair of
        # slack keeps rounding out of it): the (samples, hits) planes shrink to the few such hits
        reach = cfg.path_clearance_m + 1e-6
        lo, hi = pts.min(axis=0) - reach, pts.max(axis=0) + reach
        hits = hits[
            (hits[:, 0] >= lo[0]) & (hits[:, 0] <= hi[0]) & (hits[:, 1] >= lo[1]) & (hits[:, 1] <= hi[1])
        ]
        if not len(hits):
            return None
        dx = pts[:, 0:1] - hits[None, :, 0]  # (samples, hits), one plane per axis
        dy = pts[:, 1:2] - hits[None, :, 1]
        d2 = dx * dx + dy * dy
        near = np.flatnonzero(d2.min(axis=1) < cfg.path_clearance_m**2)
        return float(samples_s[near[-1]]) if len(near) else None


def densify(points: list[tuple[float, float]], step_m: float) -> tuple[FloatArray, npt.NDArray[np.intp]]:
    """(N, 2) points along the polyline at most `step_m` apart, its vertices kept (repeated ones once),
    and (N - 1,) the index of the polyline segment each short segment lies on.

    The tracker's projection searches a window of arc length around its last segment's start, so a
    route's long straight segments (planners return corners only) are split into short ones.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    out = [pts[:1]]
    seg_of: list[npt.NDArray[np.intp]] = []
    for k, (a, b) in enumerate(itertools.pairwise(pts)):
        length_m = float(np.hypot(*(b - a)))
        if length_m <= 1e-9:
            continue
        n = max(1, math.ceil(length_m / step_m))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
        seg_of.append(np.full(n, k, dtype=np.intp))
    segments = np.concatenate(seg_of) if seg_of else np.zeros(0, dtype=np.intp)
    return np.concatenate(out, axis=0), segments


def join_route(
    points: list[tuple[float, float]], here: tuple[float, float], window_m: float, lateral_m: float
) -> tuple[list[tuple[float, float]], int, float] | None:
    """The route `points` joined where the robot is: (points from `here` on, the route segment the
    first of them lies on, the route's arc length there), or None to drive it from its first point.

    A route begins where the edge last knew the robot to be: a pose some tens of milliseconds old when
    a goal or a sighting is answered, one planning tick old when the tick refines a route. The robot has
    driven on since, so the route's first metres lie partly behind it: its tracker would start off to
    the side of them, or face a corner it has already passed. Of the segments that begin within the
    route's first `window_m` of arc length, the last one that passes within `lateral_m` of `here` is
    taken, and the route is driven from `here` straight to that segment's end, then as planned: that
    first leg stays within `lateral_m` of the planned one. The last, not the nearest: a route that comes
    back past the robot (out of a wall's margin, where the planner had to start it, and back along the
    wall) is joined where it comes back. None when no segment passes that near: the tracker recovers
    onto the route as planned."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return None
    a, b = pts[:-1], pts[1:]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    s0 = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    ok = (length > 1e-9) & (s0 < window_m)
    if not ok.any():
        return None
    p = np.asarray(here, dtype=np.float64)
    near = np.flatnonzero(ok & (point_segment_distance(p[None, :], a, b)[0] <= lateral_m))
    if not len(near):
        return None
    k = int(near[-1])
    t = min(max(float(np.dot(p - a[k], d[k])) / float(length[k]) ** 2, 0.0), 1.0)
    rest = [(float(q[0]), float(q[1])) for q in pts[k + 1 :]]
    return [(float(p[0]), float(p[1])), *rest], k, float(s0[k] + t * length[k])


def _hit_points(
    pose: tuple[float, float, float], angles_rel_rad: FloatArray, ranges_m: FloatArray, max_range_m: float
) -> FloatArray:
    """(P, 2) map-frame end points of the beams that hit something."""
    x, y, theta = pose
    hit = np.isfinite(ranges_m) & (ranges_m < max_range_m)
    a = angles_rel_rad[hit] + theta
    r = ranges_m[hit]
    return np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)


def _front_blocked(pose: tuple[float, float, float], hits: FloatArray, cfg: PilotConfig) -> bool:
    """Whether a hit lies in the short box right in front of the robot."""
    if not len(hits):
        return False
    x, y, theta = pose
    dx, dy = hits[:, 0] - x, hits[:, 1] - y
    along = dx * math.cos(theta) + dy * math.sin(theta)
    lateral = -dx * math.sin(theta) + dy * math.cos(theta)
    return bool(
        np.any((along > 0.0) & (along <= cfg.front_guard_m) & (np.abs(lateral) <= cfg.front_half_width_m))
    )


__all__ = ["Pilot", "PilotCommand", "PilotConfig", "densify", "join_route"]
