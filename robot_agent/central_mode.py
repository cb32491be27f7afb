"""Central control mode: a robot whose decision (`Brain`) runs on the edge (edgefleet.central).

Every tick the robot drives the wheel commands in effect since the last tick, publishes its pose and
its raw scan, and takes the newest command it received; it stops when none is newer than
`command_timeout_s`. It sends no sightings (the edge derives them from the scans). It keeps its own
route book only for its status (goal, route seq, arrivals) and measures its own ground truth
(distance, collisions, the deviation from its current route) for it.
"""

from __future__ import annotations

import collections
import logging
import time

from robot_agent.body import MAX_DRIVE_S, Body, Pose2D, RangeScan
from robot_agent.brain import scan_message
from robot_agent.config import AgentConfig
from robot_agent.following import CommandFollower, TrackingMeter
from robot_agent.link import FleetLink
from robot_agent.pilot import PilotCommand
from robot_agent.route import RouteBook
from robot_agent.telemetry import Telemetry
from shared.codec import encode
from shared.messages import RobotMode, Route, WheelCommand
from shared.transport import Inbox, Received

log = logging.getLogger(__name__)

_SCANS_REMEMBERED = 256  # scan stamps kept to time the commands that answer them


class CentralCore:
    """Robot `robot_id` driven by the edge's wheel commands, for `body`, its fleet I/O on `link`.

    `follower` holds the command in effect, `meter` measures the tracking, `command_latency_ns` is the
    last command's scan stamp to its receipt (tick clock; -1: none yet), `scans_sent` the last scan's
    seq.
    """

    def __init__(self, robot_id: str, config: AgentConfig, *, body: Body, link: FleetLink) -> None:
        self.robot_id = robot_id
        self.routes = RouteBook()
        self.run_ns = time.time_ns()  # this process's run (no evidence filter here to name it)
        self.report = Telemetry(
            robot_id, config, link=link, body=body, routes=self.routes, run_ns=self.run_ns
        )
        self.meter = TrackingMeter(config.pilot)
        self.follower = CommandFollower(config.command_timeout_s)
        self.command_latency_ns = -1
        self._body = body
        self._link = link
        self._reach_m = config.sensor_range_m + config.evidence.robot_margin_m
        self._mode: RobotMode = "idle"
        self._scan_seq = 0
        self._scan_sent: collections.OrderedDict[int, int] = collections.OrderedDict()  # seq -> stamp
        self._commands_lapsed = False
        self._last_tick_ns: int | None = None
        self._scan_pub = link.publisher(link.keys.scan(robot_id))
        self._cmd_inbox: Inbox[Received] = Inbox(config.cmd_inbox_len)
        link.subscribe(link.keys.cmd(robot_id), self._cmd_inbox)

    @property
    def mode(self) -> RobotMode:
        """The robot mode of the command in effect."""
        return self._mode

    @property
    def scans_sent(self) -> int:
        """Scans published so far (their seqs count from 1, so also the last one's seq)."""
        return self._scan_seq

    def tick(self, now_ns: int) -> None:
        """One control step at `now_ns`: drive the commands in effect since the last tick, publish the
        pose and the raw scan, and account for the command in effect now."""
        body = self._body
        start_ns = now_ns if self._last_tick_ns is None else self._last_tick_ns
        self._last_tick_ns = now_ns
        self._take_commands(start_ns, now_ns)
        if now_ns > start_ns:
            for dt_s, v_mps, w_radps in self.follower.twists(
                max(start_ns, now_ns - int(MAX_DRIVE_S * 1e9)), now_ns
            ):
                body.drive(v_mps, w_radps, dt_s)
        self._link.take_routes(now_ns, self._offer_route)
        x_m, y_m, _ = body.pose
        body.see_robots(self._link.others_near(now_ns, x_m, y_m, self._reach_m))

        pose = body.pose
        self._publish_scan(now_ns, pose, body.scan())
        self.report.publish_pose(now_ns)  # every tick: the edge's controller needs it

        v_mps, w_radps, mode = self._command_in_effect(now_ns)
        s_m, segment, lateral_dev_m = self.meter.measure(pose[0], pose[1], mode)
        cmd = PilotCommand(v_mps, w_radps, mode, False, s_m, segment, lateral_dev_m)
        self.report.account(now_ns, cmd, self._mode)
        self.report.publish_status_if_due(now_ns, self._mode)

    def _offer_route(self, route: Route, *, now_ns: int, received_wall_ns: int, clock_offset_ns: int) -> bool:
        if not self.routes.offer(
            route, now_ns=now_ns, received_wall_ns=received_wall_ns, clock_offset_ns=clock_offset_ns
        ):
            return False
        self.meter.set_path(self.routes.lease.released_points if self.routes.lease else [])
        self._mode = "tracking"
        return True

    def _take_commands(self, start_ns: int, now_ns: int) -> None:
        """Take the wheel commands received since the last tick; every one is decoded, so a bad one is
        counted even when a good one follows."""
        for sample in self._cmd_inbox.drain():
            msg = self._link.decode(sample, now_ns)
            if msg is None:
                continue
            assert isinstance(msg, WheelCommand)
            # its receipt on the tick clock: within the interval it arrived in
            received_ns = min(max(sample.received_ns, start_ns), now_ns)
            if self.follower.offer(msg, received_ns=received_ns, newest_scan_seq=self._scan_seq):
                sent_ns = self._scan_sent.get(msg.for_seq)
                if sent_ns is not None:
                    self.command_latency_ns = max(0, received_ns - sent_ns)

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
            if self._mode not in ("idle", "arrived"):
                self._mode = "holding"
            return 0.0, 0.0, self._mode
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
        self._mode = mode
        return cmd.v_mps, cmd.w_radps, mode

    def _publish_scan(self, now_ns: int, pose: Pose2D, scan: RangeScan) -> None:
        self._scan_seq += 1
        self._scan_pub.put(encode(scan_message(self.robot_id, self._scan_seq, now_ns, pose, scan)))
        self._scan_sent[self._scan_seq] = now_ns
        if len(self._scan_sent) > _SCANS_REMEMBERED:
            self._scan_sent.popitem(last=False)


__all__ = ["CentralCore"]
