"""One robot's control decision, wherever it runs: the route lease, the pilot and the evidence filter,
fed the robot's pose and one range scan per control tick.

On board, the robot's core (robot_agent.onboard) calls a `Brain` on its own scan every tick. In central
control mode the edge-side controller host (edgefleet.central) calls the same class on the scans the
robot streams (`scan_message` out, `scan_arrays` back) and sends the command back; the robot follows the
commands (robot_agent.central_mode).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from robot_agent.body import Pose2D, RangeScan
from robot_agent.config import AgentConfig
from robot_agent.evidence import EvidenceConfig, EvidenceFilter
from robot_agent.kinematics import DiffDriveParams
from robot_agent.pilot import Pilot, PilotCommand, PilotConfig
from robot_agent.route import RouteBook
from robot_agent.safety import SafetyConfig, governed, inflated_scan
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import DEFAULT_ROBOT_RADIUS_M, Scenario
from shared.messages import RobotMode, Route, Scan, Sightings

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


class Brain:
    """The decision step of one robot: `RouteBook` (which route it drives, the lease), `Pilot` (the fuzzy
    tracker and the behaviours on the leased part) and `EvidenceFilter` (which sightings to send).

    `mode` is the robot mode of the last decision (or "tracking" right after a route was accepted);
    `last_command` the last decision.
    """

    def __init__(
        self,
        robot_id: str,
        grid: OccupancyGrid,
        *,
        params: DiffDriveParams,
        cruise_speed_mps: float,
        pilot_config: PilotConfig,
        evidence_config: EvidenceConfig,
        safety: SafetyConfig | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.radius_m = params.radius_m
        self.safety = safety or SafetyConfig()
        self.pilot = Pilot(params=params, cruise_speed_mps=cruise_speed_mps, config=pilot_config)
        self.routes = RouteBook()
        self.evidence = EvidenceFilter(robot_id, grid, evidence_config)
        self.mode: RobotMode = "idle"
        self.last_command: PilotCommand | None = None

    def offer_route(
        self,
        route: Route,
        *,
        now_ns: int,
        received_wall_ns: int,
        clock_offset_ns: int = 0,
        here: tuple[float, float] | None = None,
    ) -> bool:
        """Take in a route received at `now_ns` (this decision's clock); returns whether it was accepted
        (`RouteBook.offer`: the pilot then drives its released part, joined where the robot is, at
        `here`, when given: robot_agent.pilot.join_route)."""
        if not self.routes.offer(
            route, now_ns=now_ns, received_wall_ns=received_wall_ns, clock_offset_ns=clock_offset_ns
        ):
            return False
        self.pilot.set_path(self.routes.lease.released_points if self.routes.lease else [], here=here)
        self.mode = "tracking"
        return True

    def decide(
        self,
        now_ns: int,
        pose: Pose2D,
        angles_rel_rad: FloatArray,
        ranges_m: FloatArray,
        *,
        max_range_m: float,
        robots: npt.ArrayLike = (),
    ) -> PilotCommand:
        """This tick's command for the robot at `pose` with the scan (K,) beams taken there (angles
        relative to the heading, rad; ranges m, `max_range_m`: nothing hit), its speed capped to keep the
        safety distance from `robots` (x_m, y_m, radius_m) rows, the others known now
        (robot_agent.safety). Never blocks."""
        others = np.asarray(robots, dtype=np.float64).reshape(-1, 3)
        guarded = len(others) > 0 and self.safety.distance_m > 0
        if guarded:
            ranges_m = inflated_scan(pose, angles_rel_rad, ranges_m, others, self.safety.distance_m)
        cmd = self._decide(now_ns, pose, angles_rel_rad, ranges_m, max_range_m)
        if guarded and cmd.v_mps > 0.0:
            v, w = governed(
                cmd.v_mps,
                cmd.w_radps,
                tracking=cmd.mode == "tracking",
                pose=pose,
                radius_m=self.radius_m,
                others=others,
                cfg=self.safety,
            )
            if v < cmd.v_mps:
                cmd = replace(cmd, v_mps=v, w_radps=w)
        self.last_command = cmd
        self.mode = cmd.mode
        return cmd

    def _decide(
        self, now_ns: int, pose: Pose2D, angles: FloatArray, ranges: FloatArray, max_range_m: float
    ) -> PilotCommand:
        lease = self.routes.lease
        if lease is None:
            return PilotCommand(0.0, 0.0, "idle", True)
        if self.mode in ("holding", "arrived") and not self.pilot.active:
            last = self.last_command  # stays where the released part ended
            return PilotCommand(0.0, 0.0, self.mode, True, *((last.s_m, last.segment) if last else (0.0, 0)))
        if lease.expired(now_ns) and not self.pilot.behaviours_only:
            log.info(
                "%s: lease of route %d ran out: finishing its released part", self.robot_id, lease.route.seq
            )
            self.pilot.finish_with_behaviours()
        cmd = self.pilot.step(pose, angles, ranges, max_range_m=max_range_m, time_s=now_ns / 1e9)
        if not cmd.done:
            return cmd
        self.pilot.clear()
        if lease.releases_goal:
            if self.routes.mark_arrived():
                log.info("%s: arrived at goal %r", self.robot_id, lease.route.goal_id)
            return PilotCommand(0.0, 0.0, "arrived", True, cmd.s_m, cmd.segment)
        log.info("%s: end of the released part of route %d: holding", self.robot_id, lease.route.seq)
        return PilotCommand(0.0, 0.0, "holding", True, cmd.s_m, cmd.segment)

    def sightings(
        self,
        now_ns: int,
        pose: Pose2D,
        angles_rel_rad: FloatArray,
        ranges_m: FloatArray,
        *,
        max_range_m: float,
        robots: npt.ArrayLike,
    ) -> Sightings | None:
        """The sightings to send for this scan, or None (`EvidenceFilter.update`); robots: (x_m, y_m,
        radius_m) of the other robots known now, (R, 3) rows or a list of triples."""
        return self.evidence.update(
            now_ns, pose, angles_rel_rad, ranges_m, max_range_m=max_range_m, robots=robots
        )


def build_brain(robot_id: str, scenario: Scenario, config: AgentConfig) -> Brain:
    """The decision step of robot `robot_id` in `scenario` as `config` tunes it: the one the robot runs
    on board, and the one the central controller host runs for it."""
    radius_m = next((r.radius_m for r in scenario.robots if r.robot_id == robot_id), DEFAULT_ROBOT_RADIUS_M)
    return Brain(
        robot_id,
        scenario.grid,
        params=DiffDriveParams(radius_m=radius_m),
        cruise_speed_mps=config.cruise_speed_mps,
        pilot_config=config.pilot,
        evidence_config=config.evidence,
        safety=config.safety,
    )


def scan_message(robot_id: str, seq: int, stamp_ns: int, pose: Pose2D, scan: RangeScan) -> Scan:
    """The range scan taken at `pose`, as a `Scan`: beam k at angle_min + k·step, the scan's own layout."""
    x, y, theta = pose
    return Scan(
        robot_id,
        seq,
        stamp_ns,
        x,
        y,
        theta,
        ranges_m=[float(r) for r in scan.ranges_m],
        angle_min_rad=scan.angle_min_rad,
        angle_step_rad=scan.angle_step_rad,
        max_range_m=scan.max_range_m,
    )


def scan_arrays(scan: Scan) -> tuple[Pose2D, FloatArray, FloatArray]:
    """(pose, angles_rel_rad (K,), ranges_m (K,)) of a `Scan`, as `Brain.decide` takes them; for a
    full-circle sensor the angles are bit-identical to the sensor's own."""
    # numpy's linspace computes k·step + start too
    angles: FloatArray = np.arange(len(scan.ranges_m), dtype=np.float64) * scan.angle_step_rad
    angles += scan.angle_min_rad
    ranges = np.asarray(scan.ranges_m, dtype=np.float64)
    return (scan.x_m, scan.y_m, scan.heading_rad), angles, ranges


__all__ = ["Brain", "build_brain", "scan_arrays", "scan_message"]
