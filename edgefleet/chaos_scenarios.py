"""The faults of `edgefleet chaos` and the ground truth they are judged by.

`GroundTruth` listens to everything the observer's `FleetMonitor` decodes (the robots publish their true
simulated poses): robot-robot contacts (a killed or frozen robot's body stays where it stopped), lease
overruns (a robot moving on past the end of the released part of its last route after that route's
lease ran out) and, per robot, which route it drives and whether it is healthy. Each `Fault` injects one
fault into a running `ChaosRig` (edgefleet.chaos) and says when it ended and what "recovered" means.
The hostile-peer scenario, which kills nothing, is in edgefleet.chaos_hostile.
"""

from __future__ import annotations

import logging
import math
import signal
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from shared.messages import Message, Pose, Route, Status
from shared.transport import Received

if TYPE_CHECKING:
    from edgefleet.chaos import ChaosRig, ChaosSettings
    from edgefleet.monitor import FleetMonitor

log = logging.getLogger(__name__)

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


# ---- the faults -------------------------------------------------------------------------------------


@dataclass
class FaultWindow:
    """One injected fault: when it started and ended (wall ns), which robots must recover and from which
    route term on, and what the fault itself measured."""

    start_ns: int
    end_ns: int
    robots: list[str]
    min_term: int | None = None
    details: dict[str, Any] = field(default_factory=dict)


class Fault:
    """A scenario: `needs` names what it requires, `prepare` adds processes before the fleet settles,
    `inject` runs the fault, `after` adds figures once the fleet recovered (or gave up), `finish` adds
    top-level figures at the end of the run (before the robots are frozen), and `problems` judges."""

    name = ""
    recovery = ""  # what recovery_s measures, in words (goes into the JSON)
    needs_standby = False
    tolerates_exits = False  # a fleet process that exits is a finding (rig.crashed), not the end of the run
    default_duration_s = 30.0  # `--duration` when none is given

    def prepare(self, rig: ChaosRig) -> None:
        """Extra processes (a standby edge), observers; runs before the robots start."""

    def inject(self, rig: ChaosRig) -> FaultWindow:
        raise NotImplementedError

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        return {}

    def finish(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        """Top-level result fields, read once the run's `--duration` is over."""
        return {}

    def problems(self, result: dict[str, Any], settings: ChaosSettings) -> list[str]:
        """What the findings `result` show went wrong (empty: ok)."""
        problems = []
        if not result["recovered"]:
            problems.append(f"not recovered within {settings.recovery_timeout_s:g} s")
        if result["collisions"]:
            problems.append(f"{result['collisions']} collision(s)")
        if result["lease_overruns"]:
            problems.append(f"{result['lease_overruns']} lease overrun(s)")
        if result["sightings_lost"]:
            problems.append(f"{result['sightings_lost']} sighting(s) lost")
        return problems


def since_s(t_ns: int | None, t0_ns: int) -> float | None:
    return None if t_ns is None else round((t_ns - t0_ns) / 1e9, 3)


def routes_again(rig: ChaosRig, window: FaultWindow) -> dict[str, float | None]:
    return {
        rid: since_s(
            rig.truth.first_route_ns(rid, since_ns=window.end_ns, min_term=window.min_term), window.end_ns
        )
        for rid in window.robots
    }


class EdgeKill(Fault):
    name = "edge-kill"
    recovery = (
        "edge SIGKILL (t=0) and an immediate restart; recovery: every robot drives a route of the restarted "
        "edge's (higher) term, reported by its status, and moves again"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        old_term = rig.active_term()
        t0 = rig.mark_fault()
        rig.kill_edge("edge")
        rig.start_edge("edge-restarted", edge_id="edge-1")
        window = FaultWindow(t0, t0, rig.robot_ids, min_term=(old_term or 0) + 1)
        window.details["old_term"] = old_term
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        serving = rig.presence_change_ns("edge", "edge-1", True, window.start_ns)
        return {
            "new_term": rig.active_term(),
            "restarted_edge_serving_s": since_s(serving, window.start_ns),  # process start, imports, state
            "routes_again_s": routes_again(rig, window),
        }


class EdgeKillStandby(Fault):
    name = "edge-kill-standby"
    needs_standby = True
    recovery = (
        "primary edge SIGKILL (t=0), the standby takes over; recovery: every robot drives a route of the "
        "standby's (higher) term and moves again. routes_again_s: the standby's first route per robot"
    )

    def prepare(self, rig: ChaosRig) -> None:
        rig.start_edge("standby", edge_id="edge-2", standby=True)

    def inject(self, rig: ChaosRig) -> FaultWindow:
        old_term = rig.active_term()
        t0 = rig.mark_fault()
        rig.kill_edge("edge")
        window = FaultWindow(t0, t0, rig.robot_ids, min_term=(old_term or 0) + 1)
        window.details["old_term"] = old_term
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        again = routes_again(rig, window)
        times = [v for v in again.values() if v is not None]
        return {
            "new_term": rig.active_term(),
            "routes_again_s": again,
            "routes_again_max_s": max(times) if len(times) == len(again) else None,
            "edge_token_lost_s": since_s(
                rig.presence_change_ns("edge", "edge-1", False, window.start_ns), window.start_ns
            ),
        }


class RobotKill(Fault):
    name = "robot-kill"
    recovery = (
        "SIGKILL of the last robot's process (t=0); recovery: the edge's registry no longer lists it alive "
        "and every other robot drives a route sent after the kill and moves"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        victim = rig.robot_ids[-1]
        t0 = rig.mark_fault()
        rig.signal_robot(victim, signal.SIGKILL)
        rig.truth.robots[victim].parked = True
        dropped = rig.wait_edge_alive(victim, alive=False, timeout_s=4 * rig.settings.link_lease_s + 3)
        window = FaultWindow(t0, t0, [r for r in rig.robot_ids if r != victim])
        window.details.update(
            victim=victim,
            presence_lost_s=since_s(rig.presence_change_ns("robot", victim, False, t0), t0),
            edge_dropped_s=since_s(dropped, t0),
        )
        return window


class RobotFreeze(Fault):
    name = "robot-freeze"
    recovery = (
        "SIGSTOP of the last robot's process for --fault-s, then SIGCONT (t=0 at SIGCONT); recovery: every "
        "robot, the thawed one included, drives a route sent after the SIGCONT and moves. The edge must "
        "notice the frozen robot within its link lease (presence_lost_s, edge_dropped_s from t=SIGSTOP)"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        victim = rig.robot_ids[-1]
        t0 = rig.mark_fault()
        rig.signal_robot(victim, signal.SIGSTOP)
        rig.truth.robots[victim].parked = True
        freeze_s = rig.settings.fault_s
        dropped = rig.wait_edge_alive(victim, alive=False, timeout_s=freeze_s)
        rig.sleep(max(0.0, freeze_s - (time.time_ns() - t0) / 1e9))
        rig.signal_robot(victim, signal.SIGCONT)
        t1 = time.time_ns()
        rig.truth.robots[victim].parked = False
        lease_s = rig.settings.link_lease_s
        presence = rig.presence_change_ns("robot", victim, False, t0)
        window = FaultWindow(t0, t1, rig.robot_ids)
        window.details.update(
            victim=victim,
            frozen_s=round((t1 - t0) / 1e9, 3),
            link_lease_s=lease_s,
            presence_lost_s=since_s(presence, t0),
            edge_dropped_s=since_s(dropped, t0),
            noticed_within_lease=presence is not None and (presence - t0) / 1e9 <= lease_s + 0.5,
        )
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        victim = window.details["victim"]
        back = rig.presence_change_ns("robot", victim, True, window.end_ns)
        return {"presence_back_s": since_s(back, window.end_ns), "routes_again_s": routes_again(rig, window)}


class LinkCut(Fault):
    name = "link-cut"
    recovery = (
        "every robot's link emulator cut for --fault-s (t=0 when the links come back up); recovery: every "
        "robot drives a route sent after the cut and moves"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        t0 = rig.mark_fault()
        for emu in rig.emulators.values():
            emu.cut(rig.settings.fault_s)
        rig.sleep(max(0.0, rig.settings.fault_s - (time.time_ns() - t0) / 1e9))
        t1 = time.time_ns()
        window = FaultWindow(t0, t1, rig.robot_ids)
        lost = {r: since_s(rig.presence_change_ns("robot", r, False, t0), t0) for r in rig.robot_ids}
        window.details.update(cut_s=round((t1 - t0) / 1e9, 3), presence_lost_s=lost)
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        back = {
            r: since_s(rig.presence_change_ns("robot", r, True, window.end_ns), window.end_ns)
            for r in rig.robot_ids
        }
        return {"presence_back_s": back, "routes_again_s": routes_again(rig, window)}


class RouterRestart(Fault):
    name = "router-restart"
    recovery = (
        "router SIGKILL (t=0) and an immediate restart on the same port; recovery: every robot drives a "
        "route sent after the restart and moves. The observer is blind while the router is down"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        t0 = rig.mark_fault()
        rig.kill_router()
        listening = rig.start_router("router-restarted")
        window = FaultWindow(t0, t0, rig.robot_ids)
        window.details["router_listening_s"] = since_s(listening, t0)
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        return {"routes_again_s": routes_again(rig, window)}


BASIC_FAULTS: tuple[type[Fault], ...] = (
    EdgeKill,
    EdgeKillStandby,
    RobotKill,
    RobotFreeze,
    LinkCut,
    RouterRestart,
)
"""The faults of processes and links (edgefleet.chaos_hostile adds the hostile peer)."""
