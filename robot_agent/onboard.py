"""The on-board core: a robot that decides for itself, every tick, from its own range scan.

Every `tick` is one control step that never waits on the network: it drives the last command over the
interval since the last tick and publishes the pose reached (at the pose rate), drains its inboxes
without blocking (its route, the other robots' positions), senses, decides (`Brain`: the pilot on the
leased route part, the route book for the lease) and publishes sightings and status; every publication
is fire-and-forget at its own rate. The other robots are physical obstacles: those within reach are
given to the body (`Body.see_robots`), so a simulated sensor sees them and the behaviours avoid them.
"""

from __future__ import annotations

import functools

from robot_agent.body import MAX_DRIVE_S, Body
from robot_agent.brain import Brain
from robot_agent.config import AgentConfig
from robot_agent.link import FleetLink
from robot_agent.telemetry import Telemetry
from shared.codec import encode
from shared.messages import RobotMode


class OnboardCore:
    """Robot `robot_id` deciding with `brain` for `body`, its fleet I/O on `link`.

    `routes` is the brain's route book, `report` what the robot says of itself, `run_ns` the run its
    seqs count in (the evidence filter's).
    """

    def __init__(
        self, robot_id: str, brain: Brain, config: AgentConfig, *, body: Body, link: FleetLink
    ) -> None:
        self.brain = brain
        self.routes = brain.routes
        self.run_ns = brain.evidence.run_ns
        self.report = Telemetry(
            robot_id, config, link=link, body=body, routes=self.routes, run_ns=self.run_ns
        )
        self._body = body
        self._link = link
        self._reach_m = config.sensor_range_m + config.evidence.robot_margin_m
        self._last_tick_ns: int | None = None
        self._sightings_pub = link.reliable_publisher(
            link.keys.sightings(robot_id), history=config.sightings_history
        )

    @property
    def mode(self) -> RobotMode:
        """The robot mode of the last decision."""
        return self.brain.mode

    def tick(self, now_ns: int) -> None:
        """One control step at `now_ns` (wall-clock ns, the stamp of what it publishes)."""
        body, brain, report = self._body, self.brain, self.report
        dt_s = 0.0 if self._last_tick_ns is None else (now_ns - self._last_tick_ns) / 1e9
        self._last_tick_ns = now_ns
        last = report.last_command
        if last is not None and dt_s > 0.0:
            body.drive(last.v_mps, last.w_radps, min(dt_s, MAX_DRIVE_S))
        report.publish_pose_if_due(now_ns)  # the pose of now, sent before the work of sensing and deciding

        x_m, y_m, _ = body.pose
        self._link.take_routes(now_ns, functools.partial(brain.offer_route, here=(x_m, y_m)))
        # within reach: the sensor can see them, or they can explain one of its hits (its range plus
        # their radius plus the evidence filter's robot margin); the others change neither the scan nor
        # the sightings
        others = self._link.others_near(now_ns, x_m, y_m, self._reach_m)
        body.see_robots(others)

        pose = body.pose
        scan = body.scan()
        angles, ranges, max_range_m = scan.angles_rel_rad, scan.ranges_m, scan.max_range_m
        cmd = brain.decide(now_ns, pose, angles, ranges, max_range_m=max_range_m, robots=others)
        report.account(now_ns, cmd, self.mode)

        sightings = brain.sightings(now_ns, pose, angles, ranges, max_range_m=max_range_m, robots=others)
        if sightings is not None:
            self._sightings_pub.put(encode(sightings))
        report.publish_status_if_due(now_ns, self.mode)


__all__ = ["OnboardCore"]
