"""One robot agent: the on-board stack in its simulated world, talking to the fleet through a `Transport`.

Every `tick` is one control step that never waits on the network: it integrates the last command and
publishes the pose reached (at the pose rate), drains its inboxes without blocking (its route, the other
robots' positions), senses, decides (`Pilot` on the leased route part, `RouteBook` for the lease) and
publishes sightings and status; every publication is fire-and-forget at its own rate. Other robots are
physical obstacles: their latest positions become moving discs in the simulated world, so the range
sensor sees them and the behaviours avoid them.

In central control mode (`AgentConfig.control`) the decision (`Brain`) runs on the edge instead
(edgefleet.central): every tick the robot publishes its pose and its raw scan and drives the newest wheel
command it received, stopping when none is newer than `command_timeout_s`; it still measures its own
ground truth (distance, collisions, tracking deviation against its current route) for its status.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from robot_agent.brain import Brain, CommandFollower, TrackingMeter, scan_message
from robot_agent.evidence import EvidenceConfig, EvidenceFilter
from robot_agent.kinematics import DiffDriveParams, DiffDriveRobot, Perturbation
from robot_agent.others import FleetSnapshot, OtherRobots
from robot_agent.pilot import Pilot, PilotCommand, PilotConfig
from robot_agent.route import RouteBook
from robot_agent.sensor import RangeSensor
from robot_agent.world import SimWorld
from shared.bounds import DEFAULT_MAX_LEASE_S, Bounds
from shared.codec import DecodeError, decode_for_key, encode
from shared.keys import Keys, RobotTopic
from shared.maps.scenario import DEFAULT_ROBOT_RADIUS_M, Scenario
from shared.messages import FleetView, Message, Pose, RobotMode, Route, Status, WheelCommand
from shared.participant import Declarations, RejectLog
from shared.transport import SIGHTINGS_HISTORY, Inbox, Publisher, Received, Transport

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

_MAX_DT_S = 0.25
MAX_OTHER_RADIUS_M = 2.0  # an AGV's footprint; a FleetView's radius beyond it (and the scenario's) is cut
_SCANS_REMEMBERED = 256  # central: scan stamps kept to time the commands that answer them
_MIN_STATUS_GAP_NS = (
    100_000_000  # a stalled loop does not make the simulated robot jump further than this per tick
)


@functools.lru_cache(maxsize=4096)  # a few seconds of a big fleet's poses
def _decode_shared(key: str, payload: bytes, bounds: Bounds) -> Message:
    """`decode_for_key` of another robot's pose or of the edge's FleetView, memoised per process: every
    agent of a process receives the same payloads, and decoding is a pure function of (key, payload,
    bounds: the map's, no clock), so each is decoded once rather than once per agent. A payload that
    fails raises DecodeError and is not kept."""
    return decode_for_key(key, payload, bounds=bounds)


@functools.lru_cache(maxsize=64)  # a few seconds of fleet views
def _view_snapshot(key: str, payload: bytes, bounds: Bounds, max_radius_m: float) -> FleetSnapshot:
    """The robots of the FleetView `payload` on `key` as arrays, made once per process (decoded on its
    own, not in `_decode_shared`'s larger cache: a view can be large); radii above `max_radius_m` (the
    largest robot this robot knows of, at least `MAX_OTHER_RADIUS_M`) are cut to it, so a forged view
    cannot wall a robot in. Raises DecodeError for a bad one."""
    msg = decode_for_key(key, payload, bounds=bounds)
    assert isinstance(msg, FleetView)  # decode_for_key checked the message kind against the key
    return FleetSnapshot.of([(rid, x, y, min(r, max_radius_m)) for rid, x, y, _, r in msg.robots])


@dataclass(frozen=True, kw_only=True)
class AgentConfig:
    """Rates in Hz, speeds in m/s, times in seconds."""

    rate_hz: float = 20.0  # control rate (the loop that calls `tick` keeps it)
    pose_rate_hz: float = 10.0  # 10-50; at most one pose per tick (central mode: every tick)
    status_rate_hz: float = 1.0  # and on every mode change (at most every 100 ms)
    cruise_speed_mps: float = 0.5
    pose_max_age_s: float = 1.0  # other robots' poses older than this are dropped
    blocked_after_s: float = 5.0  # avoiding this long without a break: status error "blocked"
    route_inbox_len: int = 64
    pose_inbox_len: int = 10_000
    sensor_beams: int = 180  # 2° apart: sparser scans leave gaps in the fused map (see docs)
    sensor_range_m: float = 5.0
    sensor_noise_m: float = 0.01
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)
    pilot: PilotConfig = field(default_factory=PilotConfig)
    perturbation: Perturbation = field(
        default_factory=lambda: Perturbation(noise_v_mps=0.01, noise_w_radps=0.03, slip_radps=0.05)
    )
    # "onboard": the robot decides; "central": the edge decides (pose and scan out every tick, commands in)
    control: Literal["onboard", "central"] = "onboard"
    command_timeout_s: float = 0.5  # central: no command newer than this, and the robot stops
    cmd_inbox_len: int = 64
    # sightings kept on board for an edge that missed them (down, restarting, a cut link): 256 messages
    # are a minute at the evidence filter's 4 Hz cap, several minutes at a parked robot's keep-alive rate
    sightings_history: int = SIGHTINGS_HISTORY
    # where the other robots' positions come from: every robot's pose key ("poses"), or the edge's
    # FleetView ("edge": for routers whose access rules let a robot read no other robot's keys)
    others_from: Literal["poses", "edge"] = "poses"
    max_lease_s: float = DEFAULT_MAX_LEASE_S  # a route leased for longer is refused (shared.bounds)
    margin_m: float = 10.0  # coordinates received must lie within the map plus this (shared.bounds)

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "pose_rate_hz",
            "status_rate_hz",
            "cruise_speed_mps",
            "pose_max_age_s",
            "command_timeout_s",
            "max_lease_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if self.control not in ("onboard", "central"):
            raise ValueError(f"control must be 'onboard' or 'central', got {self.control!r}")
        if self.others_from not in ("poses", "edge"):
            raise ValueError(f"others_from must be 'poses' or 'edge', got {self.others_from!r}")


def build_brain(robot_id: str, scenario: Scenario, config: AgentConfig) -> Brain:
    """The decision step of robot `robot_id` in `scenario` as `config` tunes it: the one the agent runs on
    board, and the one the central controller host runs for it."""
    radius_m = next((r.radius_m for r in scenario.robots if r.robot_id == robot_id), DEFAULT_ROBOT_RADIUS_M)
    return Brain(
        robot_id,
        scenario.grid,
        params=DiffDriveParams(radius_m=radius_m),
        cruise_speed_mps=config.cruise_speed_mps,
        pilot_config=config.pilot,
        evidence_config=config.evidence,
    )


class _Every:
    """A fixed-rate trigger on the tick clock (ns): due at most once per period on average, keeping its
    phase.

    A tick up to `early_ns` before the next due time still counts, so tick jitter does not skip a sample:
    a quarter period, or half the control period where that is more (as when the trigger's rate is the
    control rate: robots ticked in turn by one loop jitter by tens of milliseconds, the last of a round
    the most), at most half its own period (a tick half a period early is nearer this due time than the
    one before)."""

    def __init__(self, rate_hz: float, tick_rate_hz: float) -> None:
        self.period_ns = int(1e9 / rate_hz)
        self.early_ns = min(self.period_ns // 2, max(self.period_ns // 4, int(0.5e9 / tick_rate_hz)))
        self.next_ns: int | None = None

    def due(self, now_ns: int) -> bool:
        if self.next_ns is not None and now_ns < self.next_ns - self.early_ns:
            return False
        if self.next_ns is None or now_ns - self.next_ns >= self.period_ns:
            self.next_ns = now_ns  # first time, or a period or more behind: restart the phase here
        self.next_ns += self.period_ns
        return True


class RobotAgent:
    """One robot: its ground truth, its on-board stack and its fleet I/O on `transport`.

    The start pose is the scenario's for a scenario robot; other ids need `start` (x_m, y_m, heading_rad).
    """

    def __init__(
        self,
        robot_id: str,
        scenario: Scenario,
        transport: Transport,
        *,
        fleet: str = "demo",
        config: AgentConfig | None = None,
        seed: int = 0,
        start: tuple[float, float, float] | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.config = cfg = config or AgentConfig()
        self.keys = Keys(fleet)
        self._area_bounds = Bounds(
            area_m=scenario.grid.extent_m, margin_m=cfg.margin_m, max_lease_s=cfg.max_lease_s
        )
        self.fault: str | None = None
        """Why the agent stopped deciding (an exception escaped its tick): it holds where it is."""
        self._radius_by_id = {r.robot_id: r.radius_m for r in scenario.robots}
        self._max_radius_m = max([MAX_OTHER_RADIUS_M, *self._radius_by_id.values()])
        if start is None:
            start = scenario.robot(robot_id).start  # KeyError for an unknown id without a start
        params = DiffDriveParams(radius_m=self._radius_by_id.get(robot_id, DEFAULT_ROBOT_RADIUS_M))
        pert = dataclasses.replace(cfg.perturbation, seed=seed)
        self.robot = DiffDriveRobot(*start, params=params, perturbation=pert)
        self.world = SimWorld(scenario.grid, scenario.hidden_obstacles)
        self._ground = SimWorld(scenario.grid, scenario.hidden_obstacles)  # never holds robots
        self.sensor = RangeSensor(
            beams=cfg.sensor_beams, max_range_m=cfg.sensor_range_m, noise_m=cfg.sensor_noise_m, seed=seed + 1
        )
        self.central = cfg.control == "central"
        # On board the decision runs here. In central mode it runs on the edge: the robot keeps its own
        # RouteBook only for its status (goal, route seq, arrivals) and measures its own tracking.
        self.brain: Brain | None = None if self.central else build_brain(robot_id, scenario, cfg)
        self.routes = self.brain.routes if self.brain is not None else RouteBook()
        # this process's run: poses, statuses and sightings count their seqs within it (edge_server.trust)
        self.run_ns = self.brain.evidence.run_ns if self.brain is not None else time.time_ns()
        self.meter = TrackingMeter(cfg.pilot)
        self.follower = CommandFollower(cfg.command_timeout_s)
        self.command_latency_ns = -1  # central: the last command's scan stamp to its receipt (tick clock)
        self._central_mode: RobotMode = "idle"
        self._scan_seq = 0
        self._scan_sent: collections.OrderedDict[int, int] = collections.OrderedDict()  # seq -> stamp
        self._commands_lapsed = False
        self._rejects = RejectLog(log, prefix=robot_id)
        self.bad_payloads = self._rejects.counts  # by reason
        self.distance_m = 0.0
        self.collisions_obstacle = 0
        self.max_lateral_dev_m = 0.0
        # the other robots: their latest positions, forgotten `pose_max_age_s` after the last news of them
        self.others = OtherRobots(robot_id, max_age_ns=int(cfg.pose_max_age_s * 1e9))
        self.last_command: PilotCommand | None = None
        self._in_contact = self._ground.collides(self.robot.x, self.robot.y, params.radius_m)
        self._last_tick_ns: int | None = None
        self._pose_seq = 0
        self._status_seq = 0
        self._pose_every = _Every(cfg.pose_rate_hz, cfg.rate_hz)
        self._status_every = _Every(cfg.status_rate_hz, cfg.rate_hz)
        self._last_status_mode: RobotMode | None = None
        self._last_status_ns = -_MIN_STATUS_GAP_NS
        self._avoiding_since_ns: int | None = None
        # (edge clock − robot clock, ping round trip) in ns from the process's clock thread; -1: none yet
        self.clock: tuple[int, int] = (0, -1)
        self.route_age_ns = -1  # last accepted route: its stamp to its receipt, on the edge's clock

        self._route_inbox: Inbox[Received] = Inbox(cfg.route_inbox_len)
        self._pose_inbox: Inbox[Received] = Inbox(cfg.pose_inbox_len)
        self._cmd_inbox: Inbox[Received] = Inbox(cfg.cmd_inbox_len)
        self._own_pose_key = self.keys.pose(robot_id)
        self._declared = Declarations()
        # Every publisher drops under congestion: a robot's control loop never waits on the network, and
        # pose and status are periodic (a lost one is replaced within a period). Sightings are evidence
        # that is not repeated: their publisher keeps the last `sightings_history` on board, and the
        # edge's reliable subscriber fetches what it missed (shared.transport, reliable keys).
        self._pose_pub = self._publisher(transport, self._own_pose_key)
        self._status_pub = self._publisher(transport, self.keys.status(robot_id))
        # central mode: no sightings from the robot (the edge derives them from the scans)
        self._sightings_pub: Publisher | None = None
        if not self.central:
            self._sightings_pub = transport.reliable_publisher(
                self.keys.sightings(robot_id), history=cfg.sightings_history
            )
            self._declared.keep_publisher(self._sightings_pub)
        self._scan_pub = self._publisher(transport, self.keys.scan(robot_id)) if self.central else None
        self._declared.keep(transport.subscribe(self.keys.route(robot_id), self._route_inbox))
        others_key = (
            self.keys.fleet_view() if cfg.others_from == "edge" else self.keys.all_robots(RobotTopic.POSE)
        )
        self._declared.keep(transport.subscribe(others_key, self._pose_inbox))
        if self.central:
            self._declared.keep(transport.subscribe(self.keys.cmd(robot_id), self._cmd_inbox))
        self._declared.keep(transport.declare_token(self.keys.alive_robot(robot_id)))

    def bounds(self, *, now_ns: int | None = None) -> Bounds:
        """What a received payload must be: on this robot's map (plus the margin) and, with `now_ns`,
        stamped near this robot's clock after the edge's clock offset."""
        return replace(self._area_bounds, now_ns=now_ns, clock_offset_ns=-self.clock[0])

    def _publisher(self, transport: Transport, key: str) -> Publisher:
        pub = transport.publisher(key, droppable=True)
        self._declared.keep_publisher(pub)
        return pub

    @property
    def mode(self) -> RobotMode:
        """The robot mode: of the last on-board decision, or, in central mode, of the command in effect;
        "holding" once the agent has failed (`fail`)."""
        if self.fault is not None:
            return "holding"
        return self.brain.mode if self.brain is not None else self._central_mode

    @property
    def pilot(self) -> Pilot:
        """The on-board pilot (on-board control only)."""
        if self.brain is None:
            raise AttributeError(f"{self.robot_id} is centrally controlled: it has no on-board pilot")
        return self.brain.pilot

    @property
    def evidence(self) -> EvidenceFilter:
        """The on-board evidence filter (on-board control only)."""
        if self.brain is None:
            raise AttributeError(f"{self.robot_id} is centrally controlled: the edge filters its evidence")
        return self.brain.evidence

    # --- the control step -------------------------------------------------------------------------------

    def tick(self, now_ns: int) -> None:
        """One control step at `now_ns` (wall-clock ns, the stamp of what it publishes); never blocks."""
        if self._declared.closed:
            return
        if self.fault is not None:
            self._tick_held(now_ns)
            return
        if self.brain is None:
            self._tick_central(now_ns)
            return
        brain = self.brain
        cfg = self.config
        dt_s = 0.0 if self._last_tick_ns is None else (now_ns - self._last_tick_ns) / 1e9
        self._last_tick_ns = now_ns
        if self.last_command is not None and dt_s > 0.0:
            self._drive(self.last_command.v_mps, self.last_command.w_radps, min(dt_s, _MAX_DT_S))
        if self._pose_every.due(now_ns):
            self._publish_pose(now_ns)  # the pose of now, sent before the work of sensing and deciding

        self._take_routes(now_ns)
        others = self._sense_others(now_ns)

        pose = self.robot.pose
        angles, ranges = self.sensor.scan(self.world, *pose)
        cmd = brain.decide(now_ns, pose, angles, ranges, max_range_m=cfg.sensor_range_m)
        self.last_command = cmd
        self._account(now_ns, cmd)

        sightings = brain.sightings(
            now_ns, pose, angles, ranges, max_range_m=cfg.sensor_range_m, robots=others
        )
        if sightings is not None and self._sightings_pub is not None:
            self._sightings_pub.put(encode(sightings))
        self._maybe_publish_status(now_ns)

    def fail(self, err: BaseException) -> None:
        """Stop deciding after `err` escaped a tick (robot_agent.fleet.run_loop catches it): the robot
        stops where it is and, from then on, only reports its pose and a "holding" status whose error
        names the fault, so the edge plans the others around it; the other agents of the process run on."""
        self.fault = f"{type(err).__name__}: {err}"[:200]
        self.last_command = None
        self.robot.v_mps = self.robot.w_radps = 0.0

    def _tick_held(self, now_ns: int) -> None:
        """A failed agent's tick: brakes on, its pose and status at their rates."""
        self.robot.v_mps = self.robot.w_radps = 0.0
        if self._pose_every.due(now_ns):
            self._publish_pose(now_ns)
        self._maybe_publish_status(now_ns)

    def _account(self, now_ns: int, cmd: PilotCommand) -> None:
        """Ground truth and the blocked timer for this tick's command."""
        if self.mode != "avoiding":
            self._avoiding_since_ns = None
        elif self._avoiding_since_ns is None:
            self._avoiding_since_ns = now_ns
        if cmd.lateral_dev_m is not None:
            self.max_lateral_dev_m = max(self.max_lateral_dev_m, abs(cmd.lateral_dev_m))

    def _maybe_publish_status(self, now_ns: int) -> None:
        # a mode change goes out at once, but no more often than every _MIN_STATUS_GAP_NS
        changed = self.mode != self._last_status_mode and now_ns - self._last_status_ns >= _MIN_STATUS_GAP_NS
        if self._status_every.due(now_ns) or changed:
            self._status_pub.put(encode(self.status(now_ns)))
            self._last_status_mode = self.mode
            self._last_status_ns = now_ns

    def _tick_central(self, now_ns: int) -> None:
        """The central-mode control step: drive the commands in effect since the last tick, publish the
        pose and the raw scan, and account for the command in effect now."""
        start_ns = now_ns if self._last_tick_ns is None else self._last_tick_ns
        self._last_tick_ns = now_ns
        self._take_commands(start_ns, now_ns)
        if now_ns > start_ns:
            for dt_s, v_mps, w_radps in self.follower.twists(
                max(start_ns, now_ns - int(_MAX_DT_S * 1e9)), now_ns
            ):
                self._drive(v_mps, w_radps, dt_s)
        self._take_routes(now_ns)
        self._sense_others(now_ns)

        pose = self.robot.pose
        _, ranges = self.sensor.scan(self.world, *pose)
        self._publish_scan(now_ns, pose, ranges)
        self._publish_pose(now_ns)  # every tick: the edge's controller needs it

        v_mps, w_radps, mode = self._command_in_effect(now_ns)
        s_m, segment, lateral_dev_m = self.meter.measure(pose[0], pose[1], mode)
        self.last_command = PilotCommand(v_mps, w_radps, mode, False, s_m, segment, lateral_dev_m)
        self._account(now_ns, self.last_command)
        self._maybe_publish_status(now_ns)

    def _command_in_effect(self, now_ns: int) -> tuple[float, float, RobotMode]:
        """(v_mps, w_radps, mode) of the command in effect now; sets the robot mode it implies."""
        cmd = self.follower.command
        if cmd is None or not self.follower.fresh(now_ns):
            if cmd is not None and not self._commands_lapsed:
                log.warning(
                    "%s: no wheel command for %.2f s: stopped",
                    self.robot_id,
                    (now_ns - self.follower.received_ns) / 1e9,
                )
            self._commands_lapsed = cmd is not None
            if self._central_mode not in ("idle", "arrived"):
                self._central_mode = "holding"
            return 0.0, 0.0, self._central_mode
        if self._commands_lapsed:
            log.info("%s: wheel commands are back", self.robot_id)
            self._commands_lapsed = False
        lease = self.routes.lease
        cmd_route = (cmd.route_term, cmd.route_seq)
        mode = cmd.mode
        if lease is not None and cmd_route < lease.order and mode in ("idle", "holding", "arrived"):
            mode = "tracking"  # the edge has not decided on this robot's newest route yet
        arrived = mode == "arrived" and lease is not None and cmd_route == lease.order
        if arrived and lease is not None and lease.releases_goal and self.routes.mark_arrived():
            log.info("%s: arrived at goal %r", self.robot_id, lease.route.goal_id)
        self._central_mode = mode
        return cmd.v_mps, cmd.w_radps, mode

    def _drive(self, v_mps: float, w_radps: float, dt_s: float) -> None:
        x0, y0 = self.robot.x, self.robot.y
        if v_mps == 0.0 and w_radps == 0.0:
            # a stop is held with the brakes on: the velocity noise model does not make it creep
            self.robot.v_mps = self.robot.w_radps = 0.0
            return
        self.robot.step(v_mps, w_radps, dt_s)
        self.distance_m += math.hypot(self.robot.x - x0, self.robot.y - y0)
        contact = self._ground.collides(self.robot.x, self.robot.y, self.robot.params.radius_m)
        if contact and not self._in_contact:  # count entries into contact, not ticks
            self.collisions_obstacle += 1
            log.warning(
                "%s: collision with an obstacle at (%.2f, %.2f)", self.robot_id, self.robot.x, self.robot.y
            )
        self._in_contact = contact

    # --- inputs -----------------------------------------------------------------------------------------

    def _bad(self, key: str, err: DecodeError) -> None:
        self._rejects.add(key, err)

    def _take_routes(self, now_ns: int) -> None:
        for sample in self._route_inbox.drain():
            try:  # a route this robot cannot take (a lease too long, off its map, a stamp far off) fails here
                msg = decode_for_key(sample.key, sample.payload, bounds=self.bounds(now_ns=now_ns))
            except DecodeError as err:
                self._bad(sample.key, err)
                continue
            assert isinstance(msg, Route)
            offset_ns = self.clock[0]
            if self.brain is not None:
                accepted = self.brain.offer_route(
                    msg, now_ns=now_ns, received_wall_ns=sample.received_ns, clock_offset_ns=offset_ns
                )
            else:
                accepted = self.routes.offer(
                    msg, now_ns=now_ns, received_wall_ns=sample.received_ns, clock_offset_ns=offset_ns
                )
                if accepted:
                    self.meter.set_path(self.routes.lease.released_points if self.routes.lease else [])
                    self._central_mode = "tracking"
            if accepted:
                self.route_age_ns = max(0, sample.received_ns + self.clock[0] - msg.stamp_ns)
                log.debug("%s: accepted route %d (term %d)", self.robot_id, msg.seq, msg.term)

    def _take_poses(self, now_ns: int) -> None:
        """Take the other robots' newest positions; only the newest sample per key is decoded."""
        samples = self._pose_inbox.drain()
        if self.config.others_from == "edge":
            self._take_fleet_view(samples, now_ns)
            return
        poses: dict[str, tuple[float, float, float]] = {}
        seen: set[str] = set()
        for sample in reversed(samples):
            if sample.key in seen or sample.key == self._own_pose_key:
                continue
            try:
                msg = _decode_shared(sample.key, sample.payload, self._area_bounds)
            except DecodeError as err:
                self._bad(sample.key, err)
                continue
            seen.add(sample.key)
            assert isinstance(msg, Pose)
            radius_m = self._radius_by_id.get(msg.robot_id, DEFAULT_ROBOT_RADIUS_M)
            poses[msg.robot_id] = (msg.x_m, msg.y_m, radius_m)
        self.others.take_poses(poses, now_ns)

    def _take_fleet_view(self, samples: list[Received], now_ns: int) -> None:
        """Take the other robots from the newest valid FleetView (own entry skipped); a robot missing from
        it stays until `pose_max_age_s` passes without news of it, as with poses."""
        for sample in reversed(samples):
            try:
                view = _view_snapshot(sample.key, sample.payload, self._area_bounds, self._max_radius_m)
            except DecodeError as err:
                self._bad(sample.key, err)
                continue
            self.others.take_view(view, now_ns)
            return

    def _take_commands(self, start_ns: int, now_ns: int) -> None:
        """Take the wheel commands received since the last tick (central mode); every one is decoded, so
        a bad one is counted even when a good one follows."""
        for sample in self._cmd_inbox.drain():
            try:
                msg = decode_for_key(sample.key, sample.payload, bounds=self.bounds(now_ns=now_ns))
            except DecodeError as err:
                self._bad(sample.key, err)
                continue
            assert isinstance(msg, WheelCommand)
            # its receipt on the tick clock: within the interval it arrived in
            received_ns = min(max(sample.received_ns, start_ns), now_ns)
            if self.follower.offer(msg, received_ns=received_ns, newest_scan_seq=self._scan_seq):
                sent_ns = self._scan_sent.get(msg.for_seq)
                if sent_ns is not None:
                    self.command_latency_ns = max(0, received_ns - sent_ns)

    def other_robots(self, now_ns: int) -> list[tuple[float, float, float]]:
        """(x_m, y_m, radius_m) of every other robot whose pose is fresh; stale ones are forgotten."""
        return [(float(x), float(y), float(r)) for x, y, r in self.others.rows(now_ns)]

    def _sense_others(self, now_ns: int) -> FloatArray:
        """Take the other robots' news and put those within reach into the simulated world; returns them,
        (K, 3) rows (x_m, y_m, radius_m). Within reach: the range sensor can see them or they can explain
        one of its hits (its range plus their radius plus the evidence filter's robot margin). The others
        change neither the scan nor the sightings, so they are left out of both."""
        self._take_poses(now_ns)
        reach_m = self.config.sensor_range_m + self.config.evidence.robot_margin_m
        near = self.others.within(self.robot.x, self.robot.y, reach_m, now_ns)
        self.world.set_dynamic_discs(near)
        return near

    # --- outputs ----------------------------------------------------------------------------------------

    def _publish_pose(self, now_ns: int) -> None:
        self._pose_seq += 1
        x, y, theta = self.robot.pose
        v, w = self.robot.twist
        msg = Pose(
            self.robot_id,
            self._pose_seq,
            now_ns,
            x,
            y,
            theta,
            speed_mps=v,
            yaw_rate_radps=w,
            run_ns=self.run_ns,
        )
        self._pose_pub.put(encode(msg))

    def _publish_scan(self, now_ns: int, pose: tuple[float, float, float], ranges: FloatArray) -> None:
        assert self._scan_pub is not None
        self._scan_seq += 1
        msg = scan_message(self.robot_id, self._scan_seq, now_ns, pose, self.sensor, ranges)
        self._scan_pub.put(encode(msg))
        self._scan_sent[self._scan_seq] = now_ns
        if len(self._scan_sent) > _SCANS_REMEMBERED:
            self._scan_sent.popitem(last=False)

    def status(self, now_ns: int) -> Status:
        """The status message of this robot now (what it publishes)."""
        self._status_seq += 1
        lease = self.routes.lease
        cmd = self.last_command
        waypoint_index = 0
        if lease is not None and cmd is not None:
            waypoint_index = min(cmd.segment + 1, max(len(lease.route.waypoints) - 1, 0))
            if self.mode == "arrived":
                waypoint_index = max(len(lease.route.waypoints) - 1, 0)
        return Status(
            robot_id=self.robot_id,
            seq=self._status_seq,
            stamp_ns=now_ns,
            mode=self.mode,
            route_seq=-1 if lease is None else lease.route.seq,
            waypoint_index=waypoint_index,
            progress_m=max(0.0, cmd.s_m) if cmd is not None and lease is not None else 0.0,
            goal_id="" if lease is None else lease.route.goal_id,
            error=f"fault: {self.fault}"
            if self.fault is not None
            else "blocked"
            if self.blocked(now_ns)
            else "",
            goals_reached=self.routes.goals_reached,
            distance_m=self.distance_m,
            collisions_obstacle=self.collisions_obstacle,
            max_lateral_dev_m=self.max_lateral_dev_m,
            route_latency_ns=self.routes.route_latency_ns,
            routes_rejected=self.routes.routes_rejected,
            payloads_rejected=sum(self.bad_payloads.values()),
            clock_offset_ns=self.clock[0],
            clock_rtt_ns=self.clock[1],
            route_age_ns=self.route_age_ns,
            run_ns=self.run_ns,
        )

    def set_clock(self, offset_ns: int, rtt_ns: int) -> None:
        """The clock estimate (shared.clock) to report and to put route stamps on this clock; any thread."""
        self.clock = (int(offset_ns), int(rtt_ns))  # one tuple: readers never see half an update

    def blocked(self, now_ns: int) -> bool:
        """Whether the behaviours have been going round something for `blocked_after_s` without a break
        (the edge reads it from the status's `error` as a reason to replan)."""
        since = self._avoiding_since_ns
        return since is not None and now_ns - since >= self.config.blocked_after_s * 1e9

    @property
    def goals_reached(self) -> int:
        return self.routes.goals_reached

    @property
    def poses_published(self) -> int:
        """Poses sent so far (their seqs count from 1 without gaps, so also the last one's seq)."""
        return self._pose_seq

    def close(self) -> None:
        """Undeclare the token, the subscribers and the publishers (the transport stays open)."""
        self._declared.close()


__all__ = ["AgentConfig", "RobotAgent", "build_brain"]
