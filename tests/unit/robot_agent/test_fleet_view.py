"""The edge's fleet view (edge/fleet): its schema and checks, the edge publishing it from its registry,
and robots with `others_from="edge"` avoiding each other through it as they do through poses."""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest

from edge_server.server import EdgeConfig, EdgeServer
from robot_agent.agent import AgentConfig, RobotAgent
from robot_agent.agent_cli import add_arguments as add_robot_arguments
from shared.codec import MAX_FLEET_ROBOTS, DecodeError, decode, decode_for_key, encode
from shared.keys import EDGE_TOPIC_MESSAGE, EdgeTopic, Keys, ParsedKey, parse_key
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Scenario, ScenarioRobot, load_scenario
from shared.membus import MemoryBus, MemoryTransport
from shared.messages import FleetView, Pose, Route
from shared.transport import Inbox, Received
from tests.support.paths import DATA

pytestmark = pytest.mark.timeout(60)

KEYS = Keys("demo")
TICK_NS = 50_000_000


def view(*robots: tuple[str, float, float, float, float], stamp_ns: int = 5) -> FleetView:
    return FleetView(stamp_ns=stamp_ns, robots=list(robots))


# --- schema -----------------------------------------------------------------------------------------------


def test_fleet_view_round_trips_on_its_key_and_reads_as_plain_msgpack() -> None:
    msg = view(("r1", 1.0, 2.0, 0.5, 0.25), ("r2", -3.0, 4.5, -1.0, 0.3))
    data = encode(msg)
    assert decode(data) == msg
    assert decode_for_key(KEYS.fleet_view(), data) == msg
    plain = msgpack.unpackb(data)
    assert plain == {
        "type": "fleet_view",
        "stamp_ns": 5,
        "robots": [["r1", 1.0, 2.0, 0.5, 0.25], ["r2", -3.0, 4.5, -1.0, 0.3]],
        "version": 1,
    }
    assert decode(msgpack.packb({"type": "fleet_view", "stamp_ns": 1})) == FleetView(1)


def test_fleet_view_key() -> None:
    assert KEYS.fleet_view() == "edgefleet/demo/edge/fleet"
    assert parse_key(KEYS.fleet_view()) == ParsedKey("demo", "edge", topic=EdgeTopic.FLEET)
    assert EDGE_TOPIC_MESSAGE[EdgeTopic.FLEET] is FleetView
    with pytest.raises(DecodeError) as err:  # another message type on the key
        decode_for_key(KEYS.fleet_view(), encode(Pose("r1", 1, 1, 0.0, 0.0, 0.0)))
    assert err.value.reason == "wrong_type"


@pytest.mark.parametrize(
    ("entry", "reason", "path"),
    [
        (("r/1", 0.0, 0.0, 0.0, 0.25), "bad_id", "$.robots[0][0]"),
        (("r1", math.nan, 0.0, 0.0, 0.25), "not_finite", "$.robots[0][1]"),
        (("r1", 0.0, math.inf, 0.0, 0.25), "not_finite", "$.robots[0][2]"),
        (("r1", 0.0, 0.0, -math.inf, 0.25), "not_finite", "$.robots[0][3]"),
        (("r1", 0.0, 0.0, 0.0, 0.0), "out_of_range", "$.robots[0][4]"),
        (("r1", 0.0, 0.0, 0.0, math.nan), "not_finite", "$.robots[0][4]"),
    ],
)
def test_bad_fleet_view_entries_are_rejected_naming_the_entry(
    entry: tuple[str, float, float, float, float], reason: str, path: str
) -> None:
    with pytest.raises(DecodeError) as err:
        decode(encode(view(entry)))
    assert (err.value.reason, err.value.path) == (reason, path)


def test_fleet_view_limits() -> None:
    entry = ("r1", 0.0, 0.0, 0.0, 0.25)
    assert decode(encode(view(*[entry] * MAX_FLEET_ROBOTS))) is not None
    with pytest.raises(DecodeError) as err:
        decode(encode(view(*[entry] * (MAX_FLEET_ROBOTS + 1))))
    assert err.value.reason == "too_long"
    with pytest.raises(DecodeError) as err:
        decode(encode(view(stamp_ns=-1)))
    assert err.value.reason == "out_of_range"
    bad_shape = msgpack.packb({"type": "fleet_view", "stamp_ns": 1, "robots": [["r1", 0.0, 0.0]]})
    with pytest.raises(DecodeError) as err:
        decode(bad_shape)
    assert err.value.reason == "schema"


# --- the edge publishes it --------------------------------------------------------------------------------


def test_the_edge_publishes_the_alive_robots_positions_at_10_hz() -> None:
    scenario = load_scenario(DATA / "crossing.toml")
    bus = MemoryBus()
    now = [time.time_ns()]
    edge = EdgeServer(bus.transport(), scenario, EdgeConfig(tasks=False), clock_ns=lambda: now[0])
    edge.activate()
    robots = {r.robot_id: bus.transport() for r in scenario.robots}
    probe = bus.transport()
    views: Inbox[Received] = Inbox()
    probe.subscribe(KEYS.fleet_view(), views)
    try:
        ids = sorted(robots)
        for rid in ids:
            robots[rid].declare_token(KEYS.alive_robot(rid))
        for k in range(20):  # 1 s at 20 Hz
            now[0] += TICK_NS
            for i, rid in enumerate(ids):
                pose = Pose(rid, k + 1, now[0], 1.0 + i, 2.0, 0.5)
                robots[rid].put(KEYS.pose(rid), encode(pose))
            edge.step()
        samples = views.drain()
        assert 9 <= len(samples) <= 11  # 10 Hz
        last = decode_for_key(samples[-1].key, samples[-1].payload)
        assert isinstance(last, FleetView)
        radius = {r.robot_id: r.radius_m for r in scenario.robots}
        assert last.robots == [(rid, 1.0 + i, 2.0, 0.5, radius[rid]) for i, rid in enumerate(ids)]
        # a robot whose poses stopped more than fleet_max_age_s ago is left out
        now[0] += int(1.5e9)
        assert edge.fleet_view(time.time_ns() + int(1.5e9)).robots == []
    finally:
        edge.stop()
        for t in [*robots.values(), probe]:
            t.close()


# --- robots read it ---------------------------------------------------------------------------------------


def room() -> Scenario:
    grid = OccupancyGrid(np.zeros((20, 40), dtype=np.int8), resolution_m=0.5)
    return Scenario("room", grid, (ScenarioRobot("r1", (2.0, 5.0, 0.0)),), (), (), Path("room.toml"))


@pytest.fixture
def bus() -> Iterator[MemoryBus]:
    yield MemoryBus()


def drive_past_r9(bus: MemoryBus, others_from: str, publish: str) -> tuple[set[str], float, RobotAgent]:
    """r1 drives (2, 5) -> (12, 5) past r9 standing at (7, 5); r9's position comes as `publish` says."""
    edge: MemoryTransport = bus.transport()
    agent = RobotAgent(
        "r1",
        room(),
        bus.transport(),
        config=AgentConfig(others_from=others_from),  # type: ignore[arg-type]
        seed=3,
    )
    now_ns = time.time_ns()
    try:
        route = Route("r1", 1, now_ns, 0, [(2.0, 5.0), (12.0, 5.0)], released=2, lease_s=60.0, goal_id="g")
        edge.put(KEYS.route("r1"), encode(route))
        modes: set[str] = set()
        min_gap_m = math.inf
        for seq in range(1, 1800):  # 90 s: passing at the safety distance takes about 46
            now_ns += TICK_NS
            if publish == "poses":
                edge.put(KEYS.pose("r9"), encode(Pose("r9", seq, now_ns, 7.0, 5.0, math.pi)))
            else:
                x, y, th = agent.robot.pose  # the edge's view holds r1 too: it must skip itself
                entries = [("r1", x, y, th, 0.25), ("r9", 7.0, 5.0, math.pi, 0.25)]
                edge.put(KEYS.fleet_view(), encode(FleetView(now_ns, entries)))
            agent.tick(now_ns)
            modes.add(agent.mode)
            x, y, _ = agent.robot.pose
            min_gap_m = min(min_gap_m, math.hypot(x - 7.0, y - 5.0) - 0.5)
            if agent.mode == "arrived":
                break
        return modes, min_gap_m, agent
    finally:
        agent.close()
        edge.close()


@pytest.mark.parametrize("others_from", ["poses", "edge"])
def test_a_robot_avoids_another_robot_from_poses_or_from_the_fleet_view(
    bus: MemoryBus, others_from: str
) -> None:
    modes, min_gap_m, agent = drive_past_r9(bus, others_from, publish=others_from)
    assert "avoiding" in modes, modes
    assert min_gap_m >= 0.3  # the safety distance
    assert agent.mode == "arrived"
    assert agent.collisions_obstacle == 0


def test_in_edge_mode_poses_are_ignored_and_stale_views_forgotten(bus: MemoryBus) -> None:
    edge = bus.transport()
    agent = RobotAgent("r1", room(), bus.transport(), config=AgentConfig(others_from="edge"), seed=1)
    try:
        now_ns = time.time_ns()
        edge.put(KEYS.pose("r9"), encode(Pose("r9", 1, now_ns, 7.0, 5.0, 0.0)))  # not subscribed
        agent.tick(now_ns)
        assert agent.other_robots(now_ns) == []
        edge.put(KEYS.fleet_view(), encode(FleetView(now_ns, [("r9", 7.0, 5.0, 0.0, 0.4)])))
        edge.put(KEYS.fleet_view(), b"\xc1")  # a bad one after it is counted; the good one still counts
        now_ns += TICK_NS
        agent.tick(now_ns)
        assert agent.other_robots(now_ns) == [(7.0, 5.0, 0.4)]
        assert agent.bad_payloads["malformed"] == 1
        for _ in range(25):  # 1.25 s without a view
            now_ns += TICK_NS
            agent.tick(now_ns)
        assert agent.other_robots(now_ns) == []
    finally:
        agent.close()
        edge.close()


def test_the_robot_cli_takes_others_from() -> None:
    p = argparse.ArgumentParser()
    add_robot_arguments(p)
    assert p.parse_args(["--id", "r1"]).others_from == "poses"
    assert p.parse_args(["--id", "r1", "--others-from", "edge"]).others_from == "edge"
    with pytest.raises(SystemExit):
        p.parse_args(["--id", "r1", "--others-from", "radio"])
    with pytest.raises(ValueError):
        AgentConfig(others_from="radio")  # type: ignore[arg-type]
