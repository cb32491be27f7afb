"""One simulated robot agent: a `SimBody`, its fleet I/O on a `Transport` (`FleetLink`), and the core
that drives the body, on board (`OnboardCore`) or as the edge commands (`CentralCore`, `AgentConfig.control`).

The cores know the body only as a `robot_agent.body.Body`, so a real base replaces `SimBody` without
touching them. This class only assembles the parts and answers for the robot as a whole: its tick, the
fault it holds for when a tick fails, and what the tools and tests read of it.
"""

from __future__ import annotations

import collections

from robot_agent.body import Pose2D
from robot_agent.brain import Brain, build_brain
from robot_agent.central_mode import CentralCore
from robot_agent.config import AgentConfig
from robot_agent.evidence import EvidenceFilter
from robot_agent.kinematics import DiffDriveRobot
from robot_agent.link import FleetLink
from robot_agent.onboard import OnboardCore
from robot_agent.others import OtherRobots
from robot_agent.pilot import Pilot, PilotCommand
from robot_agent.route import RouteBook
from robot_agent.sim_body import SimBody
from shared.bounds import Bounds
from shared.keys import Keys
from shared.maps.scenario import Scenario
from shared.messages import RobotMode, Status
from shared.transport import Transport


class RobotAgent:
    """One robot: its simulated body, its core and its fleet I/O on `transport`.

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
        start: Pose2D | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.config = cfg = config or AgentConfig()
        if start is None:
            start = scenario.robot(robot_id).start  # KeyError for an unknown id without a start
        self.body = SimBody.of_robot(robot_id, scenario, cfg, seed=seed, start=start)
        self.link = FleetLink(robot_id, scenario, transport, keys=Keys(fleet), config=cfg)
        self.core: OnboardCore | CentralCore
        if cfg.control == "central":
            self.core = CentralCore(robot_id, cfg, body=self.body, link=self.link)
        else:
            brain = build_brain(robot_id, scenario, cfg)
            self.core = OnboardCore(robot_id, brain, cfg, body=self.body, link=self.link)
        self.link.announce()

    # --- the control step -------------------------------------------------------------------------------

    def tick(self, now_ns: int) -> None:
        """One control step at `now_ns` (wall-clock ns, the stamp of what it publishes); never blocks."""
        if self.link.closed:
            return
        if self.fault is not None:
            self._tick_held(now_ns)
            return
        self.core.tick(now_ns)

    def fail(self, err: BaseException) -> None:
        """Stop deciding after `err` escaped a tick (robot_agent.fleet.run_loop catches it): the robot
        stops where it is and, from then on, only reports its pose and a "holding" status whose error
        names the fault, so the edge plans the others around it; the other agents of the process run on."""
        report = self.core.report
        report.fault = f"{type(err).__name__}: {err}"[:200]
        report.last_command = None
        self.body.drive(0.0, 0.0, 0.0)

    def _tick_held(self, now_ns: int) -> None:
        """A failed agent's tick: brakes on, its pose and status at their rates."""
        self.body.drive(0.0, 0.0, 0.0)
        self.core.report.publish_pose_if_due(now_ns)
        self.core.report.publish_status_if_due(now_ns, self.mode)

    def close(self) -> None:
        """Undeclare the token, the subscribers and the publishers (the transport stays open)."""
        self.link.close()

    # --- what it reports --------------------------------------------------------------------------------

    @property
    def mode(self) -> RobotMode:
        """The robot mode: of the last on-board decision, or, in central mode, of the command in effect;
        "holding" once the agent has failed (`fail`)."""
        return "holding" if self.fault is not None else self.core.mode

    @property
    def fault(self) -> str | None:
        """Why the agent stopped deciding (an exception escaped its tick): it holds where it is."""
        return self.core.report.fault

    def status(self, now_ns: int) -> Status:
        """The status message of this robot now (what it publishes)."""
        return self.core.report.status(now_ns, self.mode)

    @property
    def last_command(self) -> PilotCommand | None:
        return self.core.report.last_command

    @property
    def routes(self) -> RouteBook:
        return self.core.routes

    @property
    def run_ns(self) -> int:
        """This process's run: poses, statuses and sightings count their seqs in it (edge_server.trust)."""
        return self.core.run_ns

    @property
    def goals_reached(self) -> int:
        return self.core.routes.goals_reached

    @property
    def poses_published(self) -> int:
        """Poses sent so far (their seqs count from 1 without gaps, so also the last one's seq)."""
        return self.core.report.poses_published

    @property
    def max_lateral_dev_m(self) -> float:
        return self.core.report.max_lateral_dev_m

    @property
    def pose(self) -> Pose2D:
        """The body's pose now (x_m, y_m, heading_rad): its ground truth."""
        return self.body.pose

    @property
    def robot(self) -> DiffDriveRobot:
        """The body's ground-truth kinematics."""
        return self.body.robot

    @property
    def distance_m(self) -> float:
        return self.body.distance_m

    @property
    def collisions_obstacle(self) -> int:
        return self.body.collisions

    # --- its fleet I/O ----------------------------------------------------------------------------------

    @property
    def bad_payloads(self) -> collections.Counter[str]:
        """Payloads received and dropped, by reason."""
        return self.link.bad_payloads

    @property
    def others(self) -> OtherRobots:
        return self.link.others

    def other_robots(self, now_ns: int) -> list[tuple[float, float, float]]:
        """(x_m, y_m, radius_m) of every other robot whose pose is fresh; stale ones are forgotten."""
        return [(float(x), float(y), float(r)) for x, y, r in self.link.others.rows(now_ns)]

    def bounds(self, *, now_ns: int | None = None) -> Bounds:
        """What a received payload must be (`FleetLink.bounds`)."""
        return self.link.bounds(now_ns=now_ns)

    def set_clock(self, offset_ns: int, rtt_ns: int) -> None:
        """The clock estimate (shared.clock) to report and to put route stamps on this clock; any thread."""
        self.link.set_clock(offset_ns, rtt_ns)

    # --- the on-board core's parts ----------------------------------------------------------------------

    def _onboard(self, what: str) -> OnboardCore:
        if not isinstance(self.core, OnboardCore):
            raise AttributeError(f"{self.robot_id} is centrally controlled: {what}")
        return self.core

    @property
    def brain(self) -> Brain:
        """The on-board decision step (on-board control only)."""
        return self._onboard("it decides on the edge").brain

    @property
    def pilot(self) -> Pilot:
        """The on-board pilot (on-board control only)."""
        return self._onboard("it has no on-board pilot").brain.pilot

    @property
    def evidence(self) -> EvidenceFilter:
        """The on-board evidence filter (on-board control only)."""
        return self._onboard("the edge filters its evidence").brain.evidence


__all__ = ["AgentConfig", "RobotAgent", "build_brain"]
