"""Central control mode: the robot streams pose and scan, the edge-side host runs the robot's own decision
step and sends wheel commands back. On the in-memory bus (the loop closed over it, timeouts, hostile
payloads), then as real processes against a real Zenoh router."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgspec
import numpy as np
import pytest

from edgefleet.central import CentralController
from robot_agent.agent import AgentConfig, RobotAgent
from robot_agent.following import CommandFollower, TrackingMeter
from shared.codec import decode, encode
from shared.geometry import ConvexPolygon, Obstacle
from shared.keys import Keys
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Scenario, ScenarioRobot
from shared.membus import MemoryBus, MemoryTransport
from shared.messages import Pose, Route, Scan, Sightings, Status, WheelCommand
from shared.transport import Inbox, Received

pytestmark = pytest.mark.timeout(120)

KEYS = Keys("demo")
TICK_NS = 50_000_000  # 20 Hz
START = (2.0, 5.0, 0.0)
ROUTE = [(2.0, 5.0), (7.0, 5.0), (12.0, 5.0)]


def room(hidden: tuple[Obstacle, ...] = ()) -> Scenario:
    """An empty 20 m x 10 m room (0.5 m cells) with robot r1 at (2, 5) facing +x."""
    grid = OccupancyGrid(np.zeros((20, 40), dtype=np.int8), resolution_m=0.5)
    return Scenario("room", grid, (ScenarioRobot("r1", START),), (), hidden, Path("room.toml"))


class Rig:
    """A robot agent, optionally the central host, and an 'edge' on one bus; one clock for all, ahead
    of the wall clock (so a command counts as received at the start of the tick interval it came in)."""

    def __init__(
        self, scenario: Scenario, *, control: str = "central", host: bool = True, start_ns: int | None = None
    ) -> None:
        self.bus = MemoryBus()
        self.edge: MemoryTransport = self.bus.transport()
        self.inboxes: dict[str, Inbox[Received]] = {}
        for topic in ("status", "sightings", "scan", "cmd", "pose"):
            self.inboxes[topic] = Inbox(100_000)
            self.edge.subscribe(KEYS.robot("r1", topic), self.inboxes[topic])  # type: ignore[arg-type]
        config = AgentConfig(control=control)  # type: ignore[arg-type]
        self.agent = RobotAgent("r1", scenario, self.bus.transport(), config=config, seed=3)
        self.host = CentralController(scenario, self.bus.transport()) if host else None
        self.hosting = host
        self.now_ns = time.time_ns() if start_ns is None else start_ns

    def route(self, seq: int, waypoints: list[tuple[float, float]], **kw: object) -> Route:
        fields: dict[str, object] = {"released": len(waypoints), "lease_s": 60.0, "goal_id": "g1", **kw}
        msg = Route("r1", seq, self.now_ns, 0, waypoints, **fields)  # type: ignore[arg-type]
        self.edge.put(KEYS.route("r1"), encode(msg))
        return msg

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.now_ns += TICK_NS
            self.agent.tick(self.now_ns)
            if self.host is not None and self.hosting:
                self.host.poll(self.now_ns)

    def run_until(self, cond: Callable[[], bool], max_s: float) -> bool:
        for _ in range(int(max_s * 20)):
            self.tick()
            if cond():
                return True
        return False

    def taken(self, topic: str) -> list[Received]:
        return self.inboxes[topic].drain()

    def close(self) -> None:
        if self.host is not None:
            self.host.close()
        self.agent.close()
        self.edge.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig(room())
    yield r
    r.close()


def test_the_robot_drives_the_route_with_the_loop_closed_over_the_bus(rig: Rig) -> None:
    rig.tick(5)
    assert rig.agent.mode == "idle" and rig.agent.robot.pose == pytest.approx(START)
    scans = [decode(r.payload, expected=Scan) for r in rig.taken("scan")]
    assert [s.seq for s in scans] == [1, 2, 3, 4, 5]  # a scan every tick ...
    assert len(rig.taken("pose")) == 5  # ... and a pose every tick
    assert len(scans[0].ranges_m) == rig.agent.config.sensor_beams
    rig.route(1, ROUTE)
    assert rig.run_until(lambda: rig.agent.mode == "arrived", 40.0)
    x, y, _ = rig.agent.robot.pose
    assert math.hypot(x - 12.0, y - 5.0) < 0.35
    rig.tick(10)
    assert rig.agent.robot.twist == (0.0, 0.0)
    cmds = [decode(r.payload, expected=WheelCommand) for r in rig.taken("cmd")]
    assert cmds[-1].mode == "arrived" and (cmds[-1].route_term, cmds[-1].route_seq) == (0, 1)
    assert [c.for_seq for c in cmds] == list(range(1, len(cmds) + 1))  # every scan answered at once
    statuses = [decode(r.payload, expected=Status) for r in rig.taken("status")]
    last = statuses[-1]
    assert last.mode == "arrived" and last.goal_id == "g1" and last.goals_reached == 1
    assert last.distance_m == pytest.approx(10.0, abs=0.4)
    assert 0.0 < last.max_lateral_dev_m < 0.05  # measured on board, against the route
    assert last.progress_m == pytest.approx(10.0, abs=0.35)
    assert last.collisions_obstacle == 0
    assert rig.agent.core.command_latency_ns == 0  # on the bus, each command answers the scan just sent
    assert rig.host is not None and not rig.host.stats.bad_payloads


def test_same_scenario_same_controller_same_perturbations_give_the_on_board_trajectory() -> None:
    """Over a bus without delay, central control is the on-board robot: the same decision on the same
    inputs, driven over the same intervals."""
    box = ConvexPolygon.rectangle(7.0, 5.6, 7.8, 6.4)  # a hidden obstacle beside the route
    runs = []
    start_ns = time.time_ns() + 3600 * 10**9  # both runs on one clock, ahead of the wall clock
    for control in ("onboard", "central"):
        r = Rig(room((box,)), control=control, host=control == "central", start_ns=start_ns)
        try:
            r.tick(3)
            r.route(1, ROUTE)
            poses = []
            for _ in range(400):
                r.tick()
                poses.append(r.agent.robot.pose)
            # each evidence filter stamps its own run (run_ns): the rest must be the same
            sightings = [
                msgspec.structs.replace(decode(s.payload, expected=Sightings), run_ns=0)
                for s in r.taken("sightings")
            ]
            runs.append((poses, sightings, r.agent.max_lateral_dev_m, r.agent.distance_m))
        finally:
            r.close()
    (on_poses, on_sightings, on_dev, on_dist), (c_poses, c_sightings, c_dev, c_dist) = runs
    assert c_poses == on_poses
    assert c_dist == on_dist
    assert c_sightings == on_sightings  # the host's evidence filter is the robot's
    assert any(s.hits for s in c_sightings)
    assert c_dev == pytest.approx(on_dev, abs=0.005)  # measured the same way, one decision later


def test_without_commands_the_robot_stops_within_the_timeout(rig: Rig) -> None:
    rig.route(1, ROUTE)
    rig.tick(40)
    assert rig.agent.robot.twist[0] > 0.3 and rig.agent.mode == "tracking"
    rig.hosting = False  # the edge goes quiet
    timeout_ticks = round(rig.agent.config.command_timeout_s * 1e9 / TICK_NS)
    rig.tick(timeout_ticks - 1)
    assert rig.agent.robot.twist[0] > 0.3  # still on the last command
    rig.tick(2)
    mode: str = rig.agent.mode
    assert rig.agent.robot.twist == (0.0, 0.0) and mode == "holding"
    held = rig.agent.robot.pose
    rig.tick(20)
    assert rig.agent.robot.pose == held
    assert decode(rig.taken("status")[-1].payload, expected=Status).mode == "holding"
    rig.hosting = True  # it comes back: the robot drives on to the goal
    assert rig.run_until(lambda: rig.agent.mode == "arrived", 40.0)
    assert rig.agent.goals_reached == 1


def test_malformed_scans_and_commands_are_counted_and_dropped(rig: Rig) -> None:
    assert rig.host is not None
    scan_key, cmd_key = KEYS.scan("r1"), KEYS.cmd("r1")
    good = Scan("r1", 1, 1, 2.0, 5.0, 0.0, [1.0, 2.0], angle_min_rad=0.0, angle_step_rad=0.1, max_range_m=5.0)
    rig.edge.put(scan_key, b"\xc1 not msgpack")
    rig.edge.put(scan_key, encode(Pose("r1", 1, 1, 0.0, 0.0, 0.0)))
    rig.host.poll(rig.now_ns)
    for bad in (
        msgspec.structs.replace(good, robot_id="r2"),  # another robot's scan on r1's key
        msgspec.structs.replace(good, ranges_m=[1.0, math.nan]),
        msgspec.structs.replace(good, ranges_m=[-1.0, 1.0]),
    ):
        rig.edge.put(scan_key, encode(bad))
        rig.host.poll(rig.now_ns)  # one per pass: only a robot's newest scan is decoded
    assert dict(rig.host.stats.bad_payloads) == {
        "malformed": 1,
        "wrong_type": 1,
        "id_mismatch": 1,
        "not_finite": 1,
        "out_of_range": 1,
    }
    assert rig.taken("cmd") == []  # nothing answered a bad scan

    rig.tick(2)
    rig.edge.put(cmd_key, b"\xc1 junk")
    bad_cmd = WheelCommand("r1", 99, rig.now_ns, math.inf, 0.0, for_seq=2, mode="tracking")
    rig.edge.put(cmd_key, encode(bad_cmd))
    future = WheelCommand(
        "r1", 99, rig.now_ns, 1.0, 0.0, for_seq=10_000, mode="tracking"
    )  # a scan never sent
    rig.edge.put(cmd_key, encode(future))
    rig.hosting = False
    rig.tick()
    assert dict(rig.agent.bad_payloads) == {"malformed": 1, "not_finite": 1}
    assert rig.agent.core.follower.rejected == 1
    assert rig.agent.robot.twist == (0.0, 0.0)
    rig.hosting = True
    rig.route(1, ROUTE)  # both sides still work
    assert rig.run_until(lambda: rig.agent.mode == "arrived", 40.0)


def test_a_command_for_an_older_route_does_not_report_the_new_goal_reached(rig: Rig) -> None:
    rig.route(1, [(2.0, 5.0), (3.0, 5.0)], goal_id="g1")
    assert rig.run_until(lambda: rig.agent.mode == "arrived", 20.0)
    rig.hosting = False  # the host misses route 2 for a while, and still says "arrived" for route 1
    rig.route(2, [(3.0, 5.0), (8.0, 5.0)], goal_id="g2")
    assert rig.host is not None
    assert rig.host.routes_queued == 1  # not taken in: the host does not poll
    last_scan = rig.agent.core.scans_sent
    stale = WheelCommand("r1", 10_000, 1, 0.0, 0.0, for_seq=last_scan, mode="arrived", route_seq=1)
    rig.edge.put(KEYS.cmd("r1"), encode(stale))
    rig.tick()
    assert rig.agent.mode == "tracking" and rig.agent.goals_reached == 1


def test_command_follower_applies_a_command_from_its_receipt_until_it_lapses() -> None:
    f = CommandFollower(timeout_s=0.5)
    assert f.twists(0, 50) == [(50e-9, 0.0, 0.0)]
    assert f.offer(
        WheelCommand("r1", 1, 0, 1.0, 0.5, for_seq=1, mode="tracking"), received_ns=80, newest_scan_seq=1
    )
    assert f.twists(50, 100) == [(30e-9, 0.0, 0.0), (20e-9, 1.0, 0.5)]
    assert not f.offer(
        WheelCommand("r1", 1, 0, 2.0, 0.0, for_seq=1, mode="tracking"), received_ns=90, newest_scan_seq=1
    )
    timeout_ns = 500_000_000
    start = 80 + timeout_ns - 10
    assert f.twists(start, start + 20) == [(10e-9, 1.0, 0.5), (10e-9, 0.0, 0.0)]
    assert not f.fresh(start + 20) and f.fresh(start)


def test_tracking_meter_counts_deviation_only_while_tracking_after_settling() -> None:
    m = TrackingMeter()
    assert m.measure(0.0, 0.0, "tracking") == (0.0, 0, None)
    m.set_path([(0.0, 0.0), (5.0, 0.0), (5.0, 5.0)])
    assert m.measure(1.0, 0.1, "tracking")[2] is None  # not settled yet
    assert m.measure(1.1, 0.01, "tracking")[2] == pytest.approx(0.01)
    assert m.measure(1.2, 0.08, "tracking")[2] == pytest.approx(0.08)
    assert m.measure(1.3, 0.08, "avoiding")[2] is None
    assert m.measure(1.4, 0.08, "tracking")[2] is None  # settles again after the behaviours drove
    for x in np.arange(1.5, 5.0, 0.1):  # the foot point follows the robot (a windowed search) ...
        m.measure(float(x), 0.0, "tracking")
    s_m, segment, _ = m.measure(5.05, 2.0, "recovering")
    assert segment == 1 and s_m == pytest.approx(7.0, abs=0.01)  # ... round the corner onto segment 1


# --- real processes ---------------------------------------------------------------------------------------
