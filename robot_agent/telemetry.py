"""What a robot says of itself: its pose at the pose rate, its status at the status rate and on every
mode change, and what the status counts (the deviation from its route, the time it has been going round
something, the fault it holds for). Both cores (robot_agent.onboard, robot_agent.central_mode) report
through one `Telemetry`; the caller gives the robot mode, so a failed robot reports "holding".
"""

from __future__ import annotations

import logging

from robot_agent.body import Body
from robot_agent.config import AgentConfig
from robot_agent.link import FleetLink
from robot_agent.pilot import PilotCommand
from robot_agent.route import RouteBook
from shared.messages import Pose, RobotMode, Status

log = logging.getLogger(__name__)

LOG_LATERAL_M = 0.025  # a new largest lateral deviation from this on is logged (where, how fast)

# a mode change goes out at once, but no more often than this
MIN_STATUS_GAP_NS = 100_000_000


class RateTrigger:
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


class Telemetry:
    """Robot `robot_id`'s pose and status on `link`: of `body`, driving on `routes`, in run `run_ns`.

    `last_command` is the command of the last tick (None before the first and after a fault), `fault`
    why the robot stopped deciding (None while it decides).
    """

    def __init__(
        self,
        robot_id: str,
        config: AgentConfig,
        *,
        link: FleetLink,
        body: Body,
        routes: RouteBook,
        run_ns: int,
    ) -> None:
        self.robot_id = robot_id
        self.run_ns = run_ns  # this process's run: seqs count within it (edge_server.trust)
        self.fault: str | None = None
        self.last_command: PilotCommand | None = None
        self.max_lateral_dev_m = 0.0
        self._link = link
        self._body = body
        self._routes = routes
        self._blocked_after_ns = config.blocked_after_s * 1e9
        self._pose_seq = 0
        self._status_seq = 0
        self._pose_every = RateTrigger(config.pose_rate_hz, config.rate_hz)
        self._status_every = RateTrigger(config.status_rate_hz, config.rate_hz)
        self._last_status_mode: RobotMode | None = None
        self._last_status_ns = -MIN_STATUS_GAP_NS
        self._avoiding_since_ns: int | None = None

    @property
    def poses_published(self) -> int:
        """Poses sent so far (their seqs count from 1 without gaps, so also the last one's seq)."""
        return self._pose_seq

    def publish_pose(self, now_ns: int) -> None:
        """The body's pose and odometry now, stamped `now_ns`."""
        self._pose_seq += 1
        x, y, theta = self._body.pose
        v, w = self._body.twist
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
        self._link.publish_pose(msg)

    def publish_pose_if_due(self, now_ns: int) -> None:
        """The pose, at the pose rate."""
        if self._pose_every.due(now_ns):
            self.publish_pose(now_ns)

    def account(self, now_ns: int, cmd: PilotCommand, mode: RobotMode) -> None:
        """This tick's command, decided in `mode`: the blocked timer and the deviation that counts."""
        self.last_command = cmd
        if mode != "avoiding":
            self._avoiding_since_ns = None
        elif self._avoiding_since_ns is None:
            self._avoiding_since_ns = now_ns
        if cmd.lateral_dev_m is not None and abs(cmd.lateral_dev_m) > self.max_lateral_dev_m:
            self.max_lateral_dev_m = abs(cmd.lateral_dev_m)
            if self.max_lateral_dev_m >= LOG_LATERAL_M:  # where the worst deviations happen, to find why
                x, y, theta = self._body.pose
                log.info(
                    "%s: lateral deviation %.1f cm, the largest yet, at (%.2f, %.2f, %.2f rad), v %.2f m/s, "
                    "w %.2f rad/s, %.2f m along its path (segment %d)",
                    self.robot_id,
                    self.max_lateral_dev_m * 100,
                    x,
                    y,
                    theta,
                    cmd.v_mps,
                    cmd.w_radps,
                    cmd.s_m,
                    cmd.segment,
                )

    def blocked(self, now_ns: int) -> bool:
        """Whether the behaviours have been going round something for `blocked_after_s` without a break
        (the edge reads it from the status's `error` as a reason to replan)."""
        since = self._avoiding_since_ns
        return since is not None and now_ns - since >= self._blocked_after_ns

    def publish_status_if_due(self, now_ns: int, mode: RobotMode) -> None:
        """The status, at its rate or on a change of `mode` (at most every `MIN_STATUS_GAP_NS`)."""
        changed = mode != self._last_status_mode and now_ns - self._last_status_ns >= MIN_STATUS_GAP_NS
        if self._status_every.due(now_ns) or changed:
            self._link.publish_status(self.status(now_ns, mode))
            self._last_status_mode = mode
            self._last_status_ns = now_ns

    def status(self, now_ns: int, mode: RobotMode) -> Status:
        """The status message of this robot now, in `mode` (what it publishes; counts its seq)."""
        self._status_seq += 1
        lease = self._routes.lease
        cmd = self.last_command
        waypoint_index = 0
        if lease is not None and cmd is not None:
            waypoint_index = min(cmd.segment + 1, max(len(lease.route.waypoints) - 1, 0))
            if mode == "arrived":
                waypoint_index = max(len(lease.route.waypoints) - 1, 0)
        link, routes = self._link, self._routes
        return Status(
            robot_id=self.robot_id,
            seq=self._status_seq,
            stamp_ns=now_ns,
            mode=mode,
            route_seq=-1 if lease is None else lease.route.seq,
            waypoint_index=waypoint_index,
            progress_m=max(0.0, cmd.s_m) if cmd is not None and lease is not None else 0.0,
            goal_id="" if lease is None else lease.route.goal_id,
            error=self._error(now_ns),
            goals_reached=routes.goals_reached,
            distance_m=self._body.distance_m,
            collisions_obstacle=self._body.collisions,
            max_lateral_dev_m=self.max_lateral_dev_m,
            route_latency_ns=routes.route_latency_ns,
            route_latency_seq=routes.route_latency_seq,
            routes_rejected=routes.routes_rejected,
            payloads_rejected=sum(link.bad_payloads.values()),
            clock_offset_ns=link.clock[0],
            clock_rtt_ns=link.clock[1],
            route_age_ns=link.route_age_ns,
            run_ns=self.run_ns,
        )

    def _error(self, now_ns: int) -> str:
        if self.fault is not None:
            return f"fault: {self.fault}"
        return "blocked" if self.blocked(now_ns) else ""


__all__ = ["MIN_STATUS_GAP_NS", "RateTrigger", "Telemetry"]
