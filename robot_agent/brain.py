"""One robot's control decision, wherever it runs: the route lease, the pilot and the evidence filter,
fed the robot's pose and one range scan per control tick.

On board, `RobotAgent` calls a `Brain` on its own scan every tick. In central control mode the edge-side
controller host (edgefleet.central) calls the same class on the scans the robot streams and sends the
command back; the robot follows the commands with a `CommandFollower` and measures its own tracking
with a `TrackingMeter`.
"""

from __future__ import annotations

import itertools
import logging
import math

import numpy as np
import numpy.typing as npt

from robot_agent.evidence import EvidenceConfig, EvidenceFilter
from robot_agent.kinematics import DiffDriveParams
from robot_agent.paths import ReferencePath
from robot_agent.pilot import Pilot, PilotCommand, PilotConfig, densify
from robot_agent.route import RouteBook
from robot_agent.sensor import RangeSensor
from shared.maps.grid import OccupancyGrid
from shared.messages import RobotMode, Route, Scan, Sightings, WheelCommand

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
Pose2D = tuple[float, float, float]  # x_m, y_m, heading_rad in the map frame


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
    ) -> None:
        self.robot_id = robot_id
        self.pilot = Pilot(params=params, cruise_speed_mps=cruise_speed_mps, config=pilot_config)
        self.routes = RouteBook()
        self.evidence = EvidenceFilter(robot_id, grid, evidence_config)
        self.mode: RobotMode = "idle"
        self.last_command: PilotCommand | None = None

    def offer_route(
        self, route: Route, *, now_ns: int, received_wall_ns: int, clock_offset_ns: int = 0
    ) -> bool:
        """Take in a route received at `now_ns` (this decision's clock); returns whether it was accepted
        (`RouteBook.offer`: the pilot then drives its released part)."""
        if not self.routes.offer(
            route, now_ns=now_ns, received_wall_ns=received_wall_ns, clock_offset_ns=clock_offset_ns
        ):
            return False
        self.pilot.set_path(self.routes.lease.released_points if self.routes.lease else [])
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
    ) -> PilotCommand:
        """This tick's command for the robot at `pose` with the scan (K,) beams taken there (angles
        relative to the heading, rad; ranges m, `max_range_m`: nothing hit). Never blocks."""
        cmd = self._decide(now_ns, pose, angles_rel_rad, ranges_m, max_range_m)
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


class TrackingMeter:
    """Where a robot is on the released part of its route and how far off it, measured on its true pose,
    for a robot whose pilot runs elsewhere (central control mode).

    The deviation counts as on board (`PilotCommand.lateral_dev_m`): the projection on the same
    densified path with the same windowed search, counted only while the decision's mode is "tracking",
    and only once the robot has first come within `settle_band_m` of the path since the route was set
    or since the behaviours last drove (modes "avoiding" / "approaching").
    """

    def __init__(self, config: PilotConfig | None = None) -> None:
        self.config = config or PilotConfig()
        self.path: ReferencePath | None = None
        self._dense_to_route: npt.NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._segment = 0
        self._settled = False

    def set_path(self, points: list[tuple[float, float]]) -> None:
        """Measure against these map-frame points (m) from now on (fewer than two distinct: nothing)."""
        self._segment, self._settled = 0, False
        try:
            dense, self._dense_to_route = densify(points, self.config.sample_step_m)
            self.path = ReferencePath(dense, name="route")
        except ValueError:
            self.path, self._dense_to_route = None, np.zeros(0, dtype=np.intp)

    def measure(self, x_m: float, y_m: float, mode: RobotMode) -> tuple[float, int, float | None]:
        """(s_m: arc length of the foot point, segment: the route segment it is on, lateral_dev_m: the
        signed deviation that counts, or None) for the robot at (x_m, y_m) driving in `mode`."""
        if self.path is None:
            return 0.0, 0, None
        proj = self.path.project(x_m, y_m, hint=self._segment)
        self._segment = proj.segment
        segment = int(self._dense_to_route[min(proj.segment, len(self._dense_to_route) - 1)])
        if mode in ("avoiding", "approaching"):
            self._settled = False
        if mode != "tracking":
            return proj.s_m, segment, None
        self._settled = self._settled or abs(proj.lateral_dev_m) <= self.config.settle_band_m
        return proj.s_m, segment, proj.lateral_dev_m if self._settled else None


class CommandFollower:
    """The robot's side of central control: which wheel command is in effect when.

    The newest command wins, ordered by (for_seq, seq): for_seq is the robot's own scan counter, so the
    order survives a restart of the controller host. A command takes effect when it is received and
    lapses `timeout_s` later: a robot that hears nothing newer stops (the safe behaviour of a centrally
    controlled robot). `rejected` counts commands that are not newer, or answer a scan never sent.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_ns = int(timeout_s * 1e9)
        self.command: WheelCommand | None = None
        self.received_ns = 0  # when `command` was received, on the tick clock
        self.rejected = 0
        self._order: tuple[int, int] | None = None
        self._previous: tuple[float, float, int] | None = None  # (v, w, received_ns) before `command`

    def offer(self, cmd: WheelCommand, *, received_ns: int, newest_scan_seq: int) -> bool:
        """Take in a command received at `received_ns`; returns whether it is now the one in effect."""
        order = (cmd.for_seq, cmd.seq)
        if cmd.for_seq > newest_scan_seq or (self._order is not None and order <= self._order):
            self.rejected += 1
            return False
        self._order = order
        self.command, self.received_ns = cmd, received_ns
        return True

    def fresh(self, now_ns: int) -> bool:
        """Whether a command is in effect at `now_ns` (received at most `timeout_s` ago)."""
        return self.command is not None and now_ns - self.received_ns <= self.timeout_ns

    def twists(self, start_ns: int, end_ns: int) -> list[tuple[float, float, float]]:
        """The (dt_s, v_mps, w_radps) pieces to drive over [start_ns, end_ns]: the command that was in
        effect at the start until the newest one's receipt (clamped into the interval), each only until
        it lapses, then a stop. Call once per interval, in order."""
        current = None
        if self.command is not None:
            taken_ns = min(max(self.received_ns, start_ns), end_ns)
            current = (self.command.v_mps, self.command.w_radps, taken_ns, self.received_ns)

        def twist_at(t_ns: int) -> tuple[float, float]:
            if current is not None and t_ns >= current[2]:
                return (current[0], current[1]) if t_ns - current[3] < self.timeout_ns else (0.0, 0.0)
            if self._previous is not None and t_ns - self._previous[2] < self.timeout_ns:
                return self._previous[0], self._previous[1]
            return 0.0, 0.0

        marks = {start_ns, end_ns}
        if current is not None:
            marks |= {current[2], current[3] + self.timeout_ns}
        if self._previous is not None:
            marks.add(self._previous[2] + self.timeout_ns)
        points = sorted(t for t in marks if start_ns <= t <= end_ns)
        pieces: list[tuple[float, float, float]] = []
        for a, b in itertools.pairwise(points):
            v, w = twist_at(a)
            if pieces and pieces[-1][1:] == (v, w):
                pieces[-1] = (pieces[-1][0] + (b - a) / 1e9, v, w)
            else:
                pieces.append(((b - a) / 1e9, v, w))
        if current is not None:
            self._previous = (current[0], current[1], current[3])
        return pieces


def scan_message(
    robot_id: str, seq: int, stamp_ns: int, pose: Pose2D, sensor: RangeSensor, ranges_m: FloatArray
) -> Scan:
    """The scan (K,) ranges that `sensor` took at `pose`, as a `Scan`: beam k at angle_min + k·step, the
    layout of `RangeSensor.angles_rel_rad`."""
    beams = sensor.beams
    if sensor.fov_rad >= 2.0 * math.pi - 1e-12:
        angle_min, step = -math.pi, 2.0 * math.pi / beams
    elif beams > 1:
        angle_min, step = -0.5 * sensor.fov_rad, sensor.fov_rad / (beams - 1)
    else:
        angle_min, step = 0.0, 0.0
    x, y, theta = pose
    return Scan(
        robot_id,
        seq,
        stamp_ns,
        x,
        y,
        theta,
        ranges_m=[float(r) for r in ranges_m],
        angle_min_rad=angle_min,
        angle_step_rad=step,
        max_range_m=sensor.max_range_m,
    )


def scan_arrays(scan: Scan) -> tuple[Pose2D, FloatArray, FloatArray]:
    """(pose, angles_rel_rad (K,), ranges_m (K,)) of a `Scan`, as `Brain.decide` takes them; for a
    full-circle sensor the angles are bit-identical to the sensor's own."""
    # numpy's linspace computes k·step + start too
    angles: FloatArray = np.arange(len(scan.ranges_m), dtype=np.float64) * scan.angle_step_rad
    angles += scan.angle_min_rad
    ranges = np.asarray(scan.ranges_m, dtype=np.float64)
    return (scan.x_m, scan.y_m, scan.heading_rad), angles, ranges


__all__ = ["Brain", "CommandFollower", "TrackingMeter", "scan_arrays", "scan_message"]
