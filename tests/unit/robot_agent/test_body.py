"""The robot's core runs on any `Body` (robot_agent.body): here one that is not the simulated one, a
dead-reckoning stand-in with an empty scan, driven on board and from the edge's wheel commands."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from robot_agent.body import MAX_DRIVE_S, Body, FloatArray, Pose2D, RangeScan
from robot_agent.brain import build_brain
from robot_agent.central_mode import CentralCore
from robot_agent.config import AgentConfig
from robot_agent.link import FleetLink
from robot_agent.onboard import OnboardCore
from shared.codec import decode, encode
from shared.keys import Keys
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Scenario, ScenarioRobot
from shared.membus import MemoryBus
from shared.messages import Pose, Route, WheelCommand
from shared.transport import Inbox, Received

KEYS = Keys("demo")
TICK_NS = 50_000_000
T0_NS = 1_800_000_000_000_000_000
BEAMS = 180


def room() -> Scenario:
    grid = OccupancyGrid(np.zeros((20, 40), dtype=np.int8), resolution_m=0.5)
    return Scenario("room", grid, (ScenarioRobot("r1", (2.0, 5.0, 0.0)),), (), (), Path("room.toml"))


class DeadReckoning:
    """A body that moves exactly as commanded and sees nothing: what the core asks of it is recorded."""

    def __init__(self, pose: Pose2D) -> None:
        self.pose: Pose2D = pose
        self.twist: tuple[float, float] = (0.0, 0.0)
        self.distance_m = 0.0
        self.collisions = 0
        self.drives: list[tuple[float, float, float]] = []
        self.robots_seen: list[int] = []

    def drive(self, v_mps: float, w_radps: float, dt_s: float) -> None:
        self.drives.append((v_mps, w_radps, dt_s))
        x, y, theta = self.pose
        self.pose = (
            x + v_mps * dt_s * math.cos(theta),
            y + v_mps * dt_s * math.sin(theta),
            theta + w_radps * dt_s,
        )
        self.twist = (v_mps, w_radps)
        self.distance_m += abs(v_mps) * dt_s

    def see_robots(self, discs: FloatArray) -> None:
        self.robots_seen.append(len(discs))

    def scan(self) -> RangeScan:
        angles = np.linspace(-math.pi, math.pi, BEAMS, endpoint=False)
        return RangeScan(angles, np.full(BEAMS, 5.0), -math.pi, 2.0 * math.pi / BEAMS, 5.0)


def _route(bus: MemoryBus) -> None:
    wps = [(2.0, 5.0), (6.0, 5.0)]
    bus.transport().put(KEYS.route("r1"), encode(Route("r1", 1, T0_NS, 0, wps, 2, 60.0, "g1")))


def test_the_on_board_core_drives_a_body_that_is_not_simulated() -> None:
    bus, config = MemoryBus(), AgentConfig()
    poses: Inbox[Received] = Inbox(10_000)
    bus.transport().subscribe(KEYS.pose("r1"), poses)
    body = DeadReckoning((2.0, 5.0, 0.0))
    link = FleetLink("r1", room(), bus.transport(), keys=KEYS, config=config)
    the_body: Body = body  # the protocol is all the core needs
    core = OnboardCore("r1", build_brain("r1", room(), config), config, body=the_body, link=link)
    link.announce()
    _route(bus)
    now = T0_NS
    for _ in range(400):
        now += TICK_NS
        core.tick(now)
        if core.mode == "arrived":
            break
    assert core.mode == "arrived" and core.routes.goals_reached == 1
    assert body.pose[0] > 5.5 and abs(body.pose[1] - 5.0) < 0.1
    assert body.drives and all(0.0 < dt <= MAX_DRIVE_S for _, _, dt in body.drives)
    assert len(body.robots_seen) == len(body.drives) + 1  # before every scan, none near
    last = decode(poses.drain()[-1].payload, expected=Pose)
    assert last.x_m <= body.pose[0] and last.speed_mps >= 0.0  # what it publishes is the body's
    link.close()


def test_the_central_core_drives_the_edges_commands_on_the_same_body() -> None:
    bus, config = MemoryBus(), AgentConfig(control="central")
    edge = bus.transport()
    body = DeadReckoning((2.0, 5.0, 0.0))
    link = FleetLink("r1", room(), bus.transport(), keys=KEYS, config=config)
    core = CentralCore("r1", config, body=body, link=link)
    link.announce()
    _route(bus)
    now = T0_NS + TICK_NS
    core.tick(now)  # its first scan goes out
    edge.put(KEYS.cmd("r1"), encode(WheelCommand("r1", 1, now, 0.4, 0.0, for_seq=1, mode="tracking")))
    for _ in range(4):
        now += TICK_NS
        core.tick(now)
    assert core.mode == "tracking" and core.scans_sent == 5
    assert body.pose[0] > 2.0 + 0.4 * 0.15  # driven at 0.4 m/s since the command's receipt
    for _ in range(20):  # no newer command: it lapses after command_timeout_s, and the body stops
        now += TICK_NS
        core.tick(now)
    assert core.mode == "holding" and body.drives[-1][:2] == (0.0, 0.0)
    link.close()
