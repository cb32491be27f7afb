"""The ground truth `edgefleet chaos` judges its faults by.

`GroundTruth` listens to everything the observer's `FleetMonitor` decodes (the robots publish their true
simulated poses): robot-robot contacts (a killed or frozen robot's body stays where it stopped), lease
overruns (a robot moving on past the end of the released part of its last route after that route's
lease ran out) and, per robot, which route it drives and whether it is healthy.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from shared.messages import Message, Pose, Route, Status
from shared.transport import Received

if TYPE_CHECKING:
    from edgefleet.monitor import FleetMonitor

log = logging.getLogger("edgefleet.chaos_scenarios")  # the name chaos runs have always logged these under

MOVING_SPEED_MPS = 0.05  # slower than this is standing still
OVERRUN_M = 0.3  # past the released part's end by more than this is driving beyond the lease
LEASE_GRACE_NS = 300_000_000  # the observer sees a route a little before or after the robot does
LINK_GAP_NS = 500_000_000  # no pose for this long: the robot's link (or the observer's) was down
CONTACT_FRESH_NS = 300_000_000  # two live robots' poses this close in time are compared for contact
DRIVING_MODES = frozenset({"tracking", "avoiding", "approaching", "recovering"})


def beyond_end_m(route: Route, x_m: float, y_m: float) -> float | None:
    """How far (x, y) lies past the end of `route`'s released part along its last segment, m (negative:
    short of it); None when nothing is released."""
    released = route.waypoints[: route.released]
    if not released:
        return None
    ex, ey = released[-1]
    if len(released) >= 2:
        px, py = released[-2]
        seg = math.hypot(ex - px, ey - py)
        if seg > 1e-9:
            return ((x_m - ex) * (ex - px) + (y_m - ey) * (ey - py)) / seg
    return math.hypot(x_m - ex, y_m - ey)


@dataclass
class RobotTruth:
    """What the observer knows of one robot. Times are wall-clock ns as received by the observer."""

    robot_id: str
    radius_m: float
    pose: Pose | None = None
    pose_rx_ns: int = 0
    status: Status | None = None
    status_rx_ns: int = 0
    lease: tuple[int, Route] | None = None  # the route it drives, with when the observer saw it
    candidate: tuple[int, Route] | None = None  # a newer route sent while its link looked up
    parked: bool = False  # killed or frozen: its body stays at its last pose


@dataclass
class GroundTruth:
    """Contacts, lease overruns and health of the fleet, fed by `FleetMonitor.add_listener`."""

    monitor: FleetMonitor
    radius_m: dict[str, float]
    robots: dict[str, RobotTruth] = field(default_factory=dict)
    collisions_robot: int = 0
    min_separation_m: float = math.inf
    overruns: list[dict[str, Any]] = field(default_factory=list)
    in_contact: set[tuple[str, str]] = field(default_factory=set)
    _overrun_keys: set[tuple[str, int, int]] = field(default_factory=set)

    def __post_init__(self) -> None:
        for rid in self.monitor.ids:
            self.robots[rid] = RobotTruth(rid, self.radius_m.get(rid, 0.25))
        self.monitor.add_listener(self.on_message)

    # ---- feed -------------------------------------------------------------------------------------
    def on_message(self, msg: Message, sample: Received) -> None:
        rid = getattr(msg, "robot_id", "")
        robot = self.robots.get(rid)
        if robot is None:
            return
        now = sample.received_ns
        match msg:
            case Route():
                if robot.pose_rx_ns and now - robot.pose_rx_ns < LINK_GAP_NS and self._newer(robot, msg):
                    robot.candidate = (now, msg)
            case Status():
                robot.status, robot.status_rx_ns = msg, now
                self._accepted(robot, msg, now)
            case Pose():
                gap_ns = now - robot.pose_rx_ns if robot.pose_rx_ns else 0
                if robot.candidate is not None and gap_ns < LINK_GAP_NS:
                    robot.lease, robot.candidate = robot.candidate, None  # delivered: its link stayed up
                robot.pose, robot.pose_rx_ns = msg, now
                self._check_overrun(robot, msg, now, gap_ns)
                self._check_contacts(robot)

    @staticmethod
    def _newer(robot: RobotTruth, route: Route) -> bool:
        return robot.lease is None or (route.term, route.seq) > (robot.lease[1].term, robot.lease[1].seq)

    def _accepted(self, robot: RobotTruth, status: Status, now: int) -> None:
        """The route the status names (its seq; the newest such route seen before the status)."""
        if status.route_seq < 0:
            return
        for rx, route in reversed(self.monitor.routes.get(robot.robot_id, ())):
            if route.seq == status.route_seq and rx <= now:
                if self._newer(robot, route):
                    robot.lease = (rx, route)
                return

    def _check_overrun(self, robot: RobotTruth, pose: Pose, now: int, gap_ns: int) -> None:
        if robot.lease is None:
            return
        rx, route = robot.lease
        if now <= rx + int(route.lease_s * 1e9) + LEASE_GRACE_NS:
            return
        moving = abs(pose.speed_mps) > MOVING_SPEED_MPS or gap_ns >= LINK_GAP_NS  # unseen: it may have
        beyond = beyond_end_m(route, pose.x_m, pose.y_m)
        key = (robot.robot_id, route.term, route.seq)
        if moving and beyond is not None and beyond > OVERRUN_M and key not in self._overrun_keys:
            self._overrun_keys.add(key)
            event = {
                "robot": robot.robot_id,
                "route_term": route.term,
                "route_seq": route.seq,
                "beyond_end_m": round(beyond, 3),
                "speed_mps": round(pose.speed_mps, 3),
                "lease_expired_s_ago": round((now - rx) / 1e9 - route.lease_s, 2),
                "at_ns": now,
            }
            self.overruns.append(event)
            log.warning("lease overrun: %s", event)

    def _check_contacts(self, robot: RobotTruth) -> None:
        assert robot.pose is not None
        for other in self.robots.values():
            if other is robot or other.pose is None:
                continue
            fresh = abs(robot.pose.stamp_ns - other.pose.stamp_ns) <= CONTACT_FRESH_NS
            if not (fresh or other.parked):
                continue
            d = math.hypot(robot.pose.x_m - other.pose.x_m, robot.pose.y_m - other.pose.y_m)
            clearance = d - robot.radius_m - other.radius_m
            self.min_separation_m = min(self.min_separation_m, clearance)
            pair = (min(robot.robot_id, other.robot_id), max(robot.robot_id, other.robot_id))
            if clearance < 0 and pair not in self.in_contact:
                self.collisions_robot += 1
                log.warning(
                    "robots %s and %s in contact at (%.2f, %.2f)", *pair, robot.pose.x_m, robot.pose.y_m
                )
            (self.in_contact.add if clearance < 0 else self.in_contact.discard)(pair)

    # ---- judgements -------------------------------------------------------------------------------
    def collisions_obstacle(self) -> int:
        return sum(s.collisions_obstacle for s in self.monitor.status.values())

    def healthy(self, rid: str, *, since_ns: int, min_term: int | None) -> bool:
        """Robot `rid` drives a route the observer saw after `since_ns` (of term >= `min_term`), its
        status since says so, and it moves (or has arrived at its goal)."""
        r = self.robots[rid]
        if r.lease is None or r.status is None or r.pose is None:
            return False
        rx, route = r.lease
        if rx < since_ns or r.status_rx_ns < since_ns or r.pose_rx_ns < since_ns:
            return False
        if min_term is not None and route.term < min_term:
            return False
        if r.status.mode == "arrived":
            return True
        return r.status.mode in DRIVING_MODES and abs(r.pose.speed_mps) > MOVING_SPEED_MPS

    def first_route_ns(self, rid: str, *, since_ns: int, min_term: int | None) -> int | None:
        """When the observer first saw a route for `rid` after `since_ns` (of term >= `min_term`)."""
        for rx, route in self.monitor.routes.get(rid, ()):
            if rx >= since_ns and (min_term is None or route.term >= min_term):
                return rx
        return None

    def last_term(self) -> int | None:
        terms = [route.term for kept in self.monitor.routes.values() for _, route in kept]
        return max(terms, default=None)


__all__ = ["DRIVING_MODES", "MOVING_SPEED_MPS", "GroundTruth", "RobotTruth", "beyond_end_m"]
