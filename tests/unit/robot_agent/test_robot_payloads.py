"""Bad payloads on every key a robot subscribes to (its route, the other robots' poses, its wheel
commands in central mode), on the in-memory bus: the robot counts them by reason, keeps its current
lease and its view of the other robots, and keeps driving."""

from __future__ import annotations

import math

import msgspec
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.agent import AgentConfig, RobotAgent
from shared.codec import MAX_PAYLOAD_BYTES, DecodeError, decode_for_key, encode, to_plain
from shared.maps.scenario import load_scenario
from shared.membus import MemoryBus
from shared.messages import Pose, Route, WheelCommand
from tests.support.harness import CROSSING, KEYS

TICK_NS = 50_000_000
SCENARIO = load_scenario(CROSSING)


def _route(robot_id: str, now: int, **changes: object) -> bytes:
    """A route payload with `changes`, built as a plain peer would (a Route refuses bad values)."""
    base = Route(robot_id, 99, now, 0, [(1.0, 1.0)], 1, 3.0)
    return msgspec.msgpack.encode({**to_plain(base), **changes})


def _bad_payloads(robot_id: str, now: int = 10**12) -> list[bytes]:
    nan = math.nan
    return [
        b"",
        b"\xc1",
        b"\x00" * (MAX_PAYLOAD_BYTES + 1),
        encode(Route(robot_id, 1, now, 0, [(1.0, 1.0)], 1, 3.0))[:-3],  # truncated
        encode(Route(robot_id, 99, now, 0, [(nan, 1.0), (2.0, 2.0)], 2, 3.0)),  # not_finite
        encode(Route(robot_id, 99, now, 0, [(1.0, 1.0)] * 20_000, 1, 3.0)),  # too_long
        _route(robot_id, now, released=5),  # released beyond the waypoints
        encode(Route("zz", 99, now, 0, [(1.0, 1.0)], 1, 3.0)),  # id_mismatch
        encode(Route(robot_id, 99, now, 0, [(1.0, 1.0)], 1, 3.0, version=7)),  # bad_version
        encode(Pose(robot_id, 1, now, 1.0, 1.0, 0.0)),  # wrong_type on route/cmd
        msgspec.msgpack.encode({"type": "route", "robot_id": robot_id, "seq": "x"}),  # schema
        _route(robot_id, now, lease_s=1e300),  # a lease that would overflow the lease's clock
        _route(robot_id, now, lease_s=1e12),  # a lease that never runs out
        _route(robot_id, now, waypoints=[(1.0, 1.0), (5000.0, 1.0)], released=2),  # far off the map
        _route(robot_id, now, stamp_ns=now + 3600 * 10**9),  # stamped an hour ahead
        _route(robot_id, now, term=2**64 - 1),  # beyond int64
    ]


def _agent(bus: MemoryBus, robot_id: str = "a", **config: object) -> RobotAgent:
    return RobotAgent(robot_id, SCENARIO, bus.transport(), config=AgentConfig(**config), seed=1)  # type: ignore[arg-type]


def test_bad_routes_are_counted_and_the_current_lease_is_kept() -> None:
    bus = MemoryBus()
    agent, edge = _agent(bus), bus.transport()
    now = 10**12
    good = Route("a", 1, now, 0, [(17.0, 8.5), (25.0, 8.5)], 2, 3.0, goal_id="g", term=5)
    edge.put(KEYS.route("a"), encode(good))
    agent.tick(now)
    assert agent.routes.lease is not None and agent.routes.lease.route == good
    expected: dict[str, int] = {}
    for payload in _bad_payloads("a", now):
        try:
            decode_for_key(KEYS.route("a"), payload, bounds=agent.bounds(now_ns=now + TICK_NS))
        except DecodeError as err:
            expected[err.reason] = expected.get(err.reason, 0) + 1
        edge.put(KEYS.route("a"), payload)
        now += TICK_NS
        agent.tick(now)
    assert dict(agent.bad_payloads) == expected
    assert sum(expected.values()) == len(_bad_payloads("a"))
    # released, the two leases, off the map, the term; the stamp
    assert expected["out_of_range"] == 5 and expected["bad_stamp"] == 1
    assert agent.routes.lease.route == good  # nothing bad replaced it
    assert agent.status(now).payloads_rejected == len(_bad_payloads("a"))
    assert agent.mode == "tracking" and agent.collisions_obstacle == 0
    agent.close()


def _is_bad(key: str, payload: bytes) -> bool:
    try:
        decode_for_key(key, payload)
    except DecodeError:
        return True
    return False


def test_bad_poses_of_other_robots_do_not_enter_the_robots_world() -> None:
    bus = MemoryBus()
    agent, peer = _agent(bus), bus.transport()
    now = 10**12
    candidates = [*_bad_payloads("b"), encode(Pose("b", 3, now, math.inf, 1.0, 0.0))]
    bad = [b for b in candidates if _is_bad(KEYS.pose("b"), b)]
    for payload in bad:
        peer.put(KEYS.pose("b"), payload)
    peer.put("edgefleet/demo/robot/bad!id/pose", encode(Pose("a", 1, now, 1.0, 1.0, 0.0)))
    agent.tick(now)
    # newest first, each key decoded until one is good: here none is
    assert sum(agent.bad_payloads.values()) == len(bad) + 1
    assert agent.bad_payloads["bad_key"] == 1
    assert len(agent.others) == 0
    peer.put(KEYS.pose("b"), encode(Pose("b", 4, now, 20.0, 8.5, 0.0)))
    agent.tick(now + TICK_NS)
    assert set(agent.others) == {"b"}  # a good pose is still taken
    agent.close()


@settings(max_examples=200, deadline=None)
@given(payload=st.binary(max_size=400), topic=st.sampled_from(["route", "pose"]))
def test_random_bytes_on_robot_keys_never_crash_a_robot(payload: bytes, topic: str) -> None:
    bus = MemoryBus()
    agent, peer = _agent(bus), bus.transport()
    key = KEYS.route("a") if topic == "route" else KEYS.pose("b")
    peer.put(key, payload)
    agent.tick(10**12)
    agent.tick(10**12 + TICK_NS)
    assert agent.collisions_obstacle == 0
    agent.close()


def test_bad_wheel_commands_are_counted_and_the_robot_stops() -> None:
    bus = MemoryBus()
    agent, central = _agent(bus, control="central"), bus.transport()
    now = 10**12
    agent.tick(now)
    bad = [
        *_bad_payloads("a", now),
        encode(WheelCommand("a", 1, now, math.nan, 0.0, 1, "tracking")),
        encode(WheelCommand("a", 2, now, 0.5, math.inf, 1, "tracking")),
    ]
    for payload in bad:
        central.put(KEYS.cmd("a"), payload)
    for _ in range(20):  # 1 s: longer than the command timeout
        now += TICK_NS
        agent.tick(now)
    assert sum(agent.bad_payloads.values()) == len(bad)
    assert agent.last_command is not None and agent.last_command.v_mps == 0.0  # never drove garbage
    agent.close()
