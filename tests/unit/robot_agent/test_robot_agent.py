"""The robot agent on an in-memory bus (no network): routes as leases, strict decoding, other robots as
obstacles, rate-limited new evidence, a control step that never waits."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from robot_agent.agent import AgentConfig, RobotAgent
from shared.codec import decode, encode
from shared.geometry import ConvexPolygon, Obstacle
from shared.keys import Keys
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Scenario, ScenarioRobot
from shared.membus import MemoryBus, MemoryTransport
from shared.messages import Pose, Route, Sightings, Status
from shared.transport import Inbox, PresenceEvent, Received

pytestmark = pytest.mark.timeout(60)

KEYS = Keys("demo")
TICK_NS = 50_000_000  # 20 Hz
START = (2.0, 5.0, 0.0)


def room(hidden: tuple[Obstacle, ...] = ()) -> Scenario:
    """An empty 20 m x 10 m room (0.5 m cells) with robot r1 at (2, 5) facing +x."""
    grid = OccupancyGrid(np.zeros((20, 40), dtype=np.int8), resolution_m=0.5)
    return Scenario("room", grid, (ScenarioRobot("r1", START),), (), hidden, Path("room.toml"))


class Rig:
    """An agent, an 'edge' transport on the same bus, and a clock that ticks at 20 Hz."""

    def __init__(self, scenario: Scenario, config: AgentConfig | None = None) -> None:
        self.bus = MemoryBus()
        self.edge: MemoryTransport = self.bus.transport()
        self.status_inbox: Inbox[Received] = Inbox()
        self.sightings_inbox: Inbox[Received] = Inbox()
        self.edge.subscribe(KEYS.status("r1"), self.status_inbox)
        self.edge.subscribe(KEYS.sightings("r1"), self.sightings_inbox)
        self.agent = RobotAgent("r1", scenario, self.bus.transport(), fleet="demo", config=config, seed=3)
        self.now_ns = time.time_ns()
        self.k = 0

    def route(self, seq: int, waypoints: list[tuple[float, float]], **kw: object) -> Route:
        fields: dict[str, object] = {"released": len(waypoints), "lease_s": 60.0, "goal_id": "g1", **kw}
        msg = Route("r1", seq, self.now_ns, 0, waypoints, **fields)  # type: ignore[arg-type]
        self.edge.put(KEYS.route("r1"), encode(msg))
        return msg

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.now_ns += TICK_NS
            self.k += 1
            self.agent.tick(self.now_ns)

    def run_until(self, mode: str, max_s: float) -> bool:
        for _ in range(int(max_s * 20)):
            self.tick()
            if self.agent.mode == mode:
                return True
        return False

    def statuses(self) -> list[Status]:
        return [decode(r.payload, expected=Status) for r in self.status_inbox.drain()]

    def close(self) -> None:
        self.agent.close()
        self.edge.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig(room())
    yield r
    r.close()


def test_idle_until_a_route_then_drives_it_and_arrives_once_per_goal(rig: Rig) -> None:
    rig.tick(5)
    assert rig.agent.mode == "idle"
    assert rig.agent.robot.pose == pytest.approx(START)
    cause_ns = time.time_ns() - 5_000_000
    rig.route(1, [(2.0, 5.0), (7.0, 5.0), (12.0, 5.0)], cause_stamp_ns=cause_ns)
    assert rig.run_until("arrived", 40.0)
    x, y, _ = rig.agent.robot.pose
    assert math.hypot(x - 12.0, y - 5.0) < 0.1
    rig.tick(10)
    assert rig.agent.mode == "arrived" and rig.agent.robot.twist[0] == pytest.approx(0.0, abs=0.05)
    statuses = rig.statuses()
    last = statuses[-1]
    assert last.mode == "arrived" and last.goals_reached == 1 and last.goal_id == "g1" and last.route_seq == 1
    assert {s.waypoint_index for s in statuses} == {0, 1, 2}  # 0 before the route, then the next waypoint
    assert last.progress_m == pytest.approx(10.0, abs=0.1)
    assert len(statuses) <= 2 * 30  # about 1 Hz, plus a few on mode changes
    assert last.collisions_obstacle == 0
    assert last.distance_m == pytest.approx(10.0, abs=0.3)
    assert 0.0 < last.max_lateral_dev_m < 0.05
    assert last.route_latency_ns >= 5_000_000
    # a newer route to the same goal: no second count
    rig.route(2, [(12.0, 5.0), (12.02, 5.0)])
    rig.tick(20)
    assert rig.agent.goals_reached == 1


def test_stale_and_out_of_order_routes_are_rejected_and_counted(rig: Rig) -> None:
    rig.route(5, [(2.0, 5.0), (12.0, 5.0)])
    rig.tick()
    assert rig.agent.routes.last_order == (0, 5)
    rig.route(3, [(2.0, 5.0), (2.0, 9.0)])  # older
    rig.route(5, [(2.0, 5.0), (2.0, 9.0)])  # a duplicate
    rig.tick()
    assert rig.agent.routes.last_order == (0, 5)
    assert rig.agent.routes.lease is not None and rig.agent.routes.lease.route.waypoints[-1] == (12.0, 5.0)
    rig.route(0, [(2.0, 5.0), (12.0, 5.0)], term=1)  # a restarted edge: newer term, seq from 0
    rig.route(9, [(2.0, 5.0), (12.0, 5.0)], term=0)  # the old edge, late
    rig.tick(5)
    assert rig.agent.routes.last_order == (1, 0)
    assert rig.agent.status(rig.now_ns).routes_rejected == 3


def test_malformed_route_payloads_are_counted_by_reason_and_dropped(rig: Rig) -> None:
    key = KEYS.route("r1")
    rig.edge.put(key, b"\xc1 not msgpack")
    t = rig.now_ns
    rig.edge.put(key, encode(Pose("r1", 1, t, 0.0, 0.0, 0.0)))  # a pose on the route key
    rig.edge.put(key, encode(Route("r2", 1, t, 0, [(0.0, 0.0), (1.0, 0.0)], 2, 1.0)))  # another robot's
    rig.edge.put(key, encode(Route("r1", 1, t, 0, [(0.0, 0.0), (math.nan, 0.0)], 2, 1.0)))
    rig.edge.put(key, b"\x00" * 2_000_000)
    rig.tick(3)
    assert dict(rig.agent.bad_payloads) == {
        "malformed": 1,
        "wrong_type": 1,
        "id_mismatch": 1,
        "not_finite": 1,
        "oversize": 1,
    }
    assert rig.agent.routes.lease is None and rig.agent.mode == "idle"
    rig.route(1, [(2.0, 5.0), (4.0, 5.0)])  # still listening
    assert rig.run_until("arrived", 20.0)


def test_lease_expiry_finishes_the_released_part_then_holds_until_a_newer_route(rig: Rig) -> None:
    waypoints = [(2.0, 5.0), (4.0, 5.0), (6.0, 5.0), (10.0, 5.0), (14.0, 5.0)]
    rig.route(1, waypoints, released=3, lease_s=2.0)
    rig.tick(int(2.5 * 20))
    assert rig.agent.pilot.behaviours_only  # the lease ran out before the released part's end
    assert rig.agent.mode in ("approaching", "avoiding")
    assert rig.run_until("holding", 20.0)
    rig.tick(40)  # two seconds of holding: stopped at the end of the released part
    x, y, _ = rig.agent.robot.pose
    assert math.hypot(x - 6.0, y - 5.0) < 0.3
    assert rig.agent.mode == "holding" and abs(rig.agent.robot.twist[0]) < 0.03
    assert rig.statuses()[-1].mode == "holding"
    assert rig.agent.goals_reached == 0

    rig.route(2, [(x, y), (10.0, 5.0), (14.0, 5.0)], lease_s=60.0)
    rig.tick()
    assert rig.agent.mode == "tracking" or rig.agent.mode == "recovering"
    assert rig.run_until("arrived", 40.0)
    assert rig.agent.goals_reached == 1


def test_reaching_the_released_end_within_the_lease_also_holds(rig: Rig) -> None:
    rig.route(1, [(2.0, 5.0), (5.0, 5.0), (9.0, 5.0)], released=2, lease_s=60.0)
    assert rig.run_until("holding", 20.0)
    x, _, _ = rig.agent.robot.pose
    assert x == pytest.approx(5.0, abs=0.15)
    assert not rig.agent.pilot.behaviours_only


def test_another_robot_ahead_is_avoided_without_contact(rig: Rig) -> None:
    other = rig.bus.transport()
    try:
        rig.route(1, [(2.0, 5.0), (12.0, 5.0)])
        modes = set()
        min_gap_m = math.inf
        for seq in range(1, 1800):  # 90 s: passing at the safety distance takes about 46
            other.put(KEYS.pose("r9"), encode(Pose("r9", seq, rig.now_ns, 7.0, 5.0, math.pi)))
            rig.tick()
            modes.add(rig.agent.mode)
            x, y, _ = rig.agent.robot.pose
            min_gap_m = min(min_gap_m, math.hypot(x - 7.0, y - 5.0) - 0.5)  # two 0.25 m bodies
            if rig.agent.mode == "arrived":
                break
        assert "avoiding" in modes, modes
        assert min_gap_m >= 0.3  # the safety distance
        assert rig.agent.mode == "arrived"  # it went round the other robot
        assert rig.agent.collisions_obstacle == 0
    finally:
        other.close()


def test_stale_robot_poses_are_forgotten(rig: Rig) -> None:
    rig.edge.put(KEYS.pose("r9"), encode(Pose("r9", 1, rig.now_ns, 7.0, 5.0, 0.0)))
    rig.tick()
    assert rig.agent.other_robots(rig.now_ns) == [(7.0, 5.0, 0.25)]
    assert rig.agent.body.world.dynamic_obstacles
    rig.tick(25)  # 1.25 s without a new pose
    assert rig.agent.other_robots(rig.now_ns) == []
    assert not rig.agent.body.world.dynamic_obstacles


def test_sightings_are_rate_limited_and_carry_the_hidden_obstacles_hits() -> None:
    box = ConvexPolygon.rectangle(7.0, 6.0, 7.8, 6.8)  # beside the route, not on the map
    rig = Rig(room((box,)))
    try:
        rig.route(1, [(2.0, 5.0), (12.0, 5.0)])
        rig.tick(200)  # 10 s
        received = rig.sightings_inbox.drain()
        msgs = [decode(r.payload, expected=Sightings) for r in received]
        assert 5 <= len(msgs) <= 4 * 10 + 1  # at most 4 Hz
        stamps = [m.stamp_ns for m in msgs]
        assert min(np.diff(stamps)) >= 250_000_000 - 1
        hits = np.array([h for m in msgs for h in m.hits])
        assert len(hits)
        # every hit reported is the hidden box (the room's walls are on the map)
        assert np.abs(box.signed_distance(hits)).max() < 0.05
        assert any(m.free_ends for m in msgs)  # free-space evidence too
        assert max(len(r.payload) for r in received) < 1500  # subsampled
    finally:
        rig.close()


def test_a_full_pose_inbox_is_drained_without_waiting(rig: Rig) -> None:
    other = rig.bus.transport()
    try:
        for seq in range(1, 10_001):
            other.put(KEYS.pose("r2"), encode(Pose("r2", seq, rig.now_ns, 8.0, 2.0 + seq * 1e-4, 0.0)))
        other.put(KEYS.pose("r3"), b"junk")
        assert rig.agent.link.others_queued == 10_000
        rig.tick()
        # drained, with the pose the agent published itself at the start of the tick (skipped)
        assert rig.agent.link.others_queued == 0
        assert rig.agent.others["r2"].y_m == pytest.approx(2.0 + 10_000 * 1e-4)  # the newest one wins
        assert sum(rig.agent.bad_payloads.values()) == 1  # r3's junk, counted and dropped
    finally:
        other.close()


def test_close_undeclares_the_token_and_the_subscriptions(rig: Rig) -> None:
    presence: Inbox[PresenceEvent] = Inbox()
    rig.edge.watch_presence(KEYS.alive_robots(), presence)
    assert [(e.key, e.alive) for e in presence.drain()] == [(KEYS.alive_robot("r1"), True)]
    rig.agent.close()
    assert [(e.key, e.alive) for e in presence.drain()] == [(KEYS.alive_robot("r1"), False)]
    rig.route(1, [(2.0, 5.0), (12.0, 5.0)])
    assert rig.agent.link.routes_queued == 0
    rig.tick(5)  # a closed agent does nothing
    assert rig.agent.mode == "idle"
