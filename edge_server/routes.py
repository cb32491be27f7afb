"""What the edge keeps per robot between planning ticks, and the decisions made from it: whether a robot
needs a new route (a new goal, a map change across its route, off route, blocked), which part of a route
is released under the lease, and the route messages themselves.

A `RobotPlan` changes only through its own methods: a route the edge decided (`RouteDecision`, from a
planning tick or a quick repair) is `adopt`ed, one another edge sent is `follow`ed (a standby), and each
route sent is made by `route_message`. Pure logic: no transport, no planner. Positions are metres in the
map frame; waypoints are (P, 2) arrays.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

import numpy as np
import numpy.typing as npt

from shared.messages import Goal, Pose, Route, Status

FloatArray = npt.NDArray[np.float64]


class ReplanReason(StrEnum):
    """Why a robot's route is (re)planned; the order is the priority when several apply."""

    GOAL = "goal"  # a new goal (task generator or a client's goal key)
    MAP = "map"  # a map change blocks the rest of its route
    OFF_ROUTE = "off_route"
    BLOCKED = "blocked"  # no progress for a while (avoiding or holding)
    RETRY = "retry"  # the last plan failed
    REFINE = "refine"  # a quick repair is driving: plan it properly


@dataclass(frozen=True)
class RouteConfig:
    """How routes are released and when robots are replanned."""

    lease_s: float = 3.0  # a robot drives a route's released part for at most this long without news
    refresh_s: float = 1.0  # the edge re-sends every route this often, releasing further along it
    release_horizon_m: float = 6.0  # the released part reaches this far ahead of the robot
    off_route_m: float = 1.0  # a robot farther than this from its route gets a new one
    blocked_s: float = 6.0  # a robot that made less than `blocked_progress_m` in this time is blocked
    blocked_progress_m: float = 0.3
    retry_s: float = 1.0  # first wait after a failed plan, doubled per failure up to `max_retry_s`
    max_retry_s: float = 8.0
    goal_dwell_s: float = 1.0  # wait at a reached goal before the next task
    tasks_per_pass: int = 8  # new tasks handed out in one loop pass at most (0: no limit)


RouteCause = Literal["", "sighting", "goal"]
"""What caused a route whose latency is measured: a sighting (its map change blocked the route), a new
goal, or "" (none measured: a refine, a retry, a re-send, a cause without a stamp)."""

RELEASE_STUB_M = 0.05
"""A held route's stub: its last waypoint lies this far back along its last segment and is never released
while the hold lasts, so the robot stops at the one before and holds there (it does not arrive)."""

AWAITED_RECEIPTS = 32
"""Routes with a measured cause a plan awaits the robot's receipt of, at most; beyond that the oldest is
given up (a robot reports only the route it holds: one superseded before a status went out, or whose
status was lost, is never reported)."""


def route_cause(reason: ReplanReason | None, cause_ns: int) -> RouteCause:
    """The measured cause of a route that answers a planning request for `reason` stamped `cause_ns`: a
    map change's is a sighting's, a new goal's is the goal's; none without a stamp (0)."""
    if cause_ns <= 0:
        return ""
    if reason is ReplanReason.MAP:
        return "sighting"
    if reason is ReplanReason.GOAL:
        return "goal"
    return ""


_BOUND_MARGIN_M = 1e-9
"""Kept between a distance bound and a limit, far above the rounding of metre-scale coordinates."""


class Polyline:
    """A polyline's segments, computed once for many projections (a route is checked against every pose
    its robot sends). waypoints: (P, 2), P >= 1."""

    def __init__(self, waypoints: FloatArray) -> None:
        w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if not len(w):
            raise ValueError("a polyline needs at least one point")
        self.waypoints = w
        self._a = w[:-1]
        self._d = w[1:] - self._a
        self._seg_len2 = np.maximum(np.einsum("ij,ij->i", self._d, self._d), 1e-18)
        self._seg_len = np.sqrt(self._seg_len2)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])

    @functools.cached_property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): the box of the waypoints (made when first asked for)."""
        lo, hi = self.waypoints.min(axis=0), self.waypoints.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def project(self, xy: tuple[float, float]) -> tuple[float, float, int]:
        """(distance to the polyline, arc length of the nearest point, index of its segment)."""
        p = np.asarray(xy, dtype=float)
        if len(self.waypoints) == 1:
            return float(np.hypot(*(p - self.waypoints[0]))), 0.0, 0
        t = np.clip(np.einsum("ij,ij->i", p - self._a, self._d) / self._seg_len2, 0.0, 1.0)
        off = self._a + t[:, None] * self._d - p
        dist = np.hypot(off[:, 0], off[:, 1])
        i = int(np.argmin(dist))
        return float(dist[i]), float(self._cum[i] + t[i] * math.sqrt(self._seg_len2[i])), i


def polyline_project(waypoints: FloatArray, xy: tuple[float, float]) -> tuple[float, float, int]:
    """(distance to the polyline, arc length of the nearest point, index of its segment). waypoints (P, 2)."""
    return Polyline(waypoints).project(xy)


def remaining_route(
    waypoints: FloatArray, xy: tuple[float, float], *, line: Polyline | None = None
) -> FloatArray:
    """The route from the point nearest `xy` onwards: (P', 2), starting at that point. `line`: the
    waypoints' `Polyline` when the caller keeps one (the same result, without making it again)."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if len(w) < 2:
        return w.copy()
    _, s, i = (line if line is not None else Polyline(w)).project(xy)
    seg = w[i + 1] - w[i]
    seg_len = float(np.hypot(*seg))
    cum_i = float(np.sum(np.hypot(*np.diff(w[: i + 1], axis=0).T))) if i > 0 else 0.0
    t = 0.0 if seg_len == 0 else min(max((s - cum_i) / seg_len, 0.0), 1.0)
    start = w[i] + t * seg
    rest = w[i + 1 :]
    if len(rest) and np.hypot(*(rest[0] - start)) < 1e-6:
        return rest.copy()
    return np.vstack([start, rest])


def split_at(waypoints: FloatArray, horizon_m: float) -> tuple[FloatArray, int]:
    """The waypoints with a point inserted at `horizon_m` of arc length (unless one is within 1 cm of it
    or the route is shorter), and how many leading waypoints reach exactly that far: the lease's
    released part ends at the horizon, or at the goal when it is nearer."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if len(w) < 2:
        return w.copy(), len(w)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(w, axis=0).T))])
    if horizon_m >= cum[-1] - 0.01:
        return w.copy(), len(w)
    i = int(np.searchsorted(cum, horizon_m, side="right"))  # cum[i-1] <= horizon < cum[i]
    if horizon_m - cum[i - 1] < 0.01:
        return w.copy(), i
    t = (horizon_m - cum[i - 1]) / (cum[i] - cum[i - 1])
    point = w[i - 1] + t * (w[i] - w[i - 1])
    return np.vstack([w[:i], point, w[i:]]), i + 1


@dataclass(frozen=True)
class RouteDecision:
    """A route the edge decided to send robot `robot_id`: `waypoints` from where the robot is, planned on
    map `map_version`, answering the request stamped `cause_ns` (0: none). `cause`: what caused it, when
    its latency is measured ("sighting" or "goal": counted, and the robot's receipt awaited; `route_cause`);
    `repair`: a quick repair, which the planner refines next; `hold_s`: the robot holds at the route's
    second-last waypoint this long (the last is a stub, `RELEASE_STUB_M`), then is planned again;
    `resolution`: a way out of a deadlock (edge_server.deadlock), which no planning tick that started
    before it may replace."""

    robot_id: str
    waypoints: FloatArray
    map_version: int
    cause_ns: int = 0
    cause: RouteCause = ""
    repair: bool = False
    hold_s: float = 0.0
    resolution: bool = False

    @property
    def sighting(self) -> bool:
        """Whether a sighting caused it."""
        return self.cause == "sighting"


@dataclass
class RobotPlan:
    """The edge's view of one robot's task and route."""

    robot_id: str
    radius_m: float
    goal: Goal | None = None
    waypoints: FloatArray | None = None  # the current route, from where it was planned
    route_goal_id: str = ""
    route_map_version: int = 0
    seq: int = 0  # of the last route sent
    sent_ns: int = 0
    pending: ReplanReason | None = None
    pending_cause_ns: int = 0
    failures: int = 0
    retry_after_ns: int = 0
    goal_reached_ns: int = 0  # when the current goal was reached (0: not reached)
    goals_reached: int = 0
    progress_mark: tuple[int, float, float] | None = None  # (ns, x, y) for the blocked test
    still_since_ns: int = 0  # since when it has stayed near the mark (0: no mark); a request keeps it
    held: bool = False  # the current route is held (edge_server.deadlock's yield): its stub is never released
    hold_until_ns: int = 0  # ... and the robot holds on it until then (it is planned again after)
    resolved_ns: int = 0  # when its current route came from a deadlock resolution (0: it did not)
    # route seq -> its measured cause, for routes awaiting the robot's receipt (oldest first, at most
    # AWAITED_RECEIPTS)
    awaited_receipts: dict[int, RouteCause] = field(default_factory=dict)
    # (the waypoints it was made from, their Polyline): routes are replaced, never changed in place
    _polyline: tuple[FloatArray, Polyline] | None = field(default=None, init=False, repr=False, compare=False)
    # (route line, x, y, distance) of the last pose projected on it, for `check_off_route`'s bound
    _off_route_anchor: tuple[Polyline, float, float, float] | None = field(
        default=None, init=False, repr=False, compare=False
    )

    def polyline(self) -> Polyline | None:
        """The current route as a `Polyline` (made once per route), or None without one."""
        if self.waypoints is None:
            return None
        if self._polyline is None or self._polyline[0] is not self.waypoints:
            self._polyline = (self.waypoints, Polyline(self.waypoints))
        return self._polyline[1]

    def rest_of_route(self, x_m: float, y_m: float) -> FloatArray:
        """`remaining_route` of the current route from (x_m, y_m), on its kept `Polyline`. Needs a route."""
        assert self.waypoints is not None
        return remaining_route(self.waypoints, (x_m, y_m), line=self.polyline())

    def route_current(self) -> bool:
        """Whether the robot has a route for its current goal, not reached yet (one to re-send)."""
        if self.waypoints is None or self.goal_reached_ns:
            return False
        return self.route_goal_id == (self.goal.goal_id if self.goal else "")

    def adopt(self, decision: RouteDecision, now_ns: int = 0) -> None:
        """Make `decision`'s route the current one (sent next, by `route_message`). A planned route ends
        the failures; a quick repair asks the planner to refine it; a held one holds from `now_ns`."""
        self.waypoints = decision.waypoints
        self.route_goal_id = self.goal.goal_id if self.goal else ""
        self.route_map_version = decision.map_version
        self.progress_mark = None
        self.held = decision.hold_s > 0
        self.resolved_ns = now_ns if decision.resolution else 0
        self.hold_until_ns = now_ns + int(decision.hold_s * 1e9) if self.held else 0
        if decision.repair:
            self.pending, self.pending_cause_ns = ReplanReason.REFINE, 0
        else:
            self.failures = 0

    def follow(self, route: Route, now_ns: int) -> None:
        """Take `route`, another edge's route for this robot (a standby following the active edge), as its
        own: its waypoints, seq and goal (which travels only as the route's end); nothing is pending."""
        self.waypoints = np.asarray(route.waypoints, dtype=float).reshape(-1, 2)
        self.seq = route.seq
        self.sent_ns = now_ns
        self.route_goal_id = route.goal_id
        self.route_map_version = route.map_version
        if self.goal is None or self.goal.goal_id != route.goal_id:
            x_m, y_m = route.waypoints[-1]
            self.goal = Goal(route.robot_id, route.goal_id, route.stamp_ns, x_m, y_m)
            self.goal_reached_ns = 0
        self.pending, self.pending_cause_ns = None, 0
        self.failures, self.retry_after_ns = 0, 0

    def take_request(self) -> tuple[ReplanReason | None, int]:
        """The pending request (reason, cause stamp), handed to a planning tick: no longer pending."""
        taken = (self.pending, self.pending_cause_ns)
        self.pending = None
        return taken

    def route_receipt(self, route_seq: int) -> RouteCause | None:
        """The robot reports it received route `route_seq`: its measured cause ("sighting" or "goal"),
        once, for a route that had one; else None."""
        return self.awaited_receipts.pop(route_seq, None)

    def request(self, reason: ReplanReason, cause_ns: int = 0) -> None:
        """Ask for a plan; a higher-priority reason (earlier in ReplanReason) wins over a pending one."""
        order = list(ReplanReason)
        if self.pending is None or order.index(reason) < order.index(self.pending):
            self.pending, self.pending_cause_ns = reason, cause_ns
        elif reason == self.pending and cause_ns:
            self.pending_cause_ns = min(self.pending_cause_ns or cause_ns, cause_ns)

    def set_goal(self, goal: Goal) -> None:
        self.goal = goal
        self.goal_reached_ns = 0
        self.failures = 0
        self.retry_after_ns = 0
        self.request(ReplanReason.GOAL, goal.stamp_ns)

    def check_progress(self, pose: Pose, now_ns: int, cfg: RouteConfig) -> None:
        """Mark the robot blocked when it has a route and an unreached goal but has not moved (unless it
        holds where it was told to): every `blocked_s` it stays within `blocked_progress_m`."""
        if self.goal is None or self.goal_reached_ns or self.waypoints is None or self.holding(now_ns):
            self.progress_mark = None
            self.still_since_ns = 0
            return
        if self.progress_mark is None:  # a new route: the stall it may not have ended goes on counting
            self.progress_mark = (now_ns, pose.x_m, pose.y_m)
            self.still_since_ns = self.still_since_ns or now_ns
            return
        t0, x0, y0 = self.progress_mark
        if math.hypot(pose.x_m - x0, pose.y_m - y0) >= cfg.blocked_progress_m:
            self.progress_mark = (now_ns, pose.x_m, pose.y_m)
            self.still_since_ns = now_ns
        elif now_ns - t0 >= cfg.blocked_s * 1e9:
            self.request(ReplanReason.BLOCKED, pose.stamp_ns)
            self.progress_mark = (now_ns, pose.x_m, pose.y_m)  # asked again after another blocked_s

    def holding(self, now_ns: int) -> bool:
        """Whether the robot holds on a held route (`RouteDecision.hold_s`) at `now_ns`."""
        return self.hold_until_ns > now_ns

    def stalled_s(self, now_ns: int) -> float:
        """How long the robot with a goal has made no progress (the blocked test's; 0 while it moves)."""
        return 0.0 if not self.still_since_ns else max(0, now_ns - self.still_since_ns) / 1e9

    def check_off_route(self, pose: Pose, cfg: RouteConfig) -> None:
        if self.waypoints is None or self.goal is None or self.goal_reached_ns:
            return
        line = self.polyline()
        assert line is not None
        anchor = self._off_route_anchor
        if anchor is not None and anchor[0] is line:
            # A point's distance to a fixed line changes no faster than the point moves: while the last
            # projected distance plus the way moved since stays under the limit, so does the distance.
            _, x0, y0, d0 = anchor
            if d0 + math.hypot(pose.x_m - x0, pose.y_m - y0) < cfg.off_route_m - _BOUND_MARGIN_M:
                return
        dist, _, _ = line.project((pose.x_m, pose.y_m))
        self._off_route_anchor = (line, pose.x_m, pose.y_m, dist)
        if dist > cfg.off_route_m:
            self.request(ReplanReason.OFF_ROUTE, pose.stamp_ns)

    def on_status(self, status: Status, now_ns: int) -> bool:
        """Take in a status; True when it reports the current goal reached (the first time)."""
        if (
            self.goal is not None
            and not self.goal_reached_ns
            and status.mode == "arrived"
            and status.goal_id == self.goal.goal_id
        ):
            self.goal_reached_ns = now_ns
            self.goals_reached += 1
            self.pending = None
            return True
        return False

    def failed(self, now_ns: int, cfg: RouteConfig) -> None:
        self.failures += 1
        wait_s = min(cfg.retry_s * 2 ** (self.failures - 1), cfg.max_retry_s)
        self.retry_after_ns = now_ns + int(wait_s * 1e9)
        self.request(ReplanReason.RETRY)

    def ready(self, now_ns: int) -> bool:
        """Has a pending request that may be planned now (a goal, and no back-off running)."""
        return self.pending is not None and self.goal is not None and now_ns >= self.retry_after_ns

    def route_message(
        self,
        waypoints: FloatArray,
        *,
        now_ns: int,
        term: int,
        map_version: int,
        cfg: RouteConfig,
        cause_ns: int,
        cause: RouteCause = "",
    ) -> Route:
        """The next Route for `waypoints` (which start at the robot): a new seq, the lease's released part.
        `cause`: what caused it ("sighting", "goal"); with one, the robot's receipt of it is awaited
        (`route_receipt`)."""
        self.seq += 1
        self.sent_ns = now_ns
        if cause:
            self.awaited_receipts[self.seq] = cause
            while len(self.awaited_receipts) > AWAITED_RECEIPTS:
                del self.awaited_receipts[next(iter(self.awaited_receipts))]
        goal_id = self.goal.goal_id if self.goal is not None else ""
        points, released = split_at(waypoints, cfg.release_horizon_m)
        if self.held and len(points) >= 2:
            released = min(released, len(points) - 1)  # never the stub: it holds, it does not arrive
        return Route(
            robot_id=self.robot_id,
            seq=self.seq,
            stamp_ns=now_ns,
            map_version=map_version,
            waypoints=[(round(float(x), 3), round(float(y), 3)) for x, y in points],
            released=released,
            lease_s=cfg.lease_s,
            goal_id=goal_id,
            term=term,
            cause_stamp_ns=max(0, cause_ns),
        )


__all__ = ["AWAITED_RECEIPTS", "RELEASE_STUB_M", "Polyline", "ReplanReason", "RobotPlan", "RouteCause"]
__all__ += ["RouteConfig", "RouteDecision", "polyline_project", "remaining_route", "route_cause", "split_at"]
