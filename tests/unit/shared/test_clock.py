"""Clock offset estimation (shared.clock): the NTP-style estimator on synthetic exchanges, the edge's clock
queryable and a robot process's pinger over real Zenoh on one host, and the edge's offset-corrected pose
age and the robot's route age on the in-memory bus."""

from __future__ import annotations

import random
import time

import msgpack
import pytest

from edge_server.server import EdgeConfig, EdgeServer
from robot_agent.agent import RobotAgent
from shared.clock import ClockSync, decode_clock_reply, encode_clock_reply
from shared.codec import DecodeError, decode, encode
from shared.keys import Keys
from shared.maps.scenario import Scenario, load_scenario
from shared.membus import MemoryBus
from shared.messages import Pose, Route, Status
from tests.support.paths import DATA

pytestmark = pytest.mark.timeout(60)

MS = 1_000_000


@pytest.fixture(scope="module")
def crossing() -> Scenario:
    return load_scenario(DATA / "crossing.toml")


def exchange(
    t0_ns: int, offset_ns: int, up_ns: int, down_ns: int, service_ns: int = 20_000
) -> tuple[int, int, int, int]:
    """The four stamps of one ping: the server's clock is the client's + `offset_ns`."""
    t1 = t0_ns + up_ns + offset_ns
    t2 = t1 + service_ns
    t3 = t2 - offset_ns + down_ns
    return t0_ns, t1, t2, t3


def test_symmetric_exchange_gives_the_exact_offset() -> None:
    sync = ClockSync()
    assert sync.estimate() is None
    assert sync.add(*exchange(10**15, offset_ns=-7_300_000, up_ns=2 * MS, down_ns=2 * MS))
    est = sync.estimate()
    assert est is not None
    assert est.offset_ns == -7_300_000
    assert est.rtt_ns == 4 * MS
    assert est.error_ns == 2 * MS


def test_min_rtt_filter_with_asymmetric_queueing_delays() -> None:
    """Queueing adds random delay each way; the fastest exchange bounds the true offset within rtt/2."""
    rng = random.Random(3)
    true_offset = 3_700_000
    sync = ClockSync(window=16)
    naive = []
    t = 10**15
    for _ in range(16):
        up = 1 * MS + int(rng.expovariate(1 / (20 * MS)))  # heavy uplink queueing
        down = 1 * MS + int(rng.expovariate(1 / (2 * MS)))
        stamps = exchange(t, true_offset, up, down)
        assert sync.add(*stamps)
        naive.append(((stamps[1] - stamps[0]) + (stamps[2] - stamps[3])) // 2)
        t += 2_000 * MS
    est = sync.estimate()
    assert est is not None
    assert abs(est.offset_ns - true_offset) <= est.error_ns
    # the filter does much better than the average exchange
    mean_error = sum(abs(n - true_offset) for n in naive) / len(naive)
    assert abs(est.offset_ns - true_offset) < mean_error / 3
    assert abs(est.offset_ns - true_offset) < 2 * MS


def test_a_constant_asymmetry_shows_as_half_its_difference_within_the_bound() -> None:
    sync = ClockSync()
    sync.add(*exchange(0, offset_ns=0, up_ns=9 * MS, down_ns=1 * MS))
    est = sync.estimate()
    assert est is not None
    assert est.offset_ns == 4 * MS  # (up − down) / 2: the limit of any two-way method
    assert est.error_ns == 5 * MS


def test_window_forgets_old_exchanges() -> None:
    sync = ClockSync(window=2)
    sync.add(*exchange(0, 0, 1 * MS, 1 * MS))  # fastest, but then pushed out
    sync.add(*exchange(10, 5 * MS, 10 * MS, 10 * MS))
    sync.add(*exchange(20, 5 * MS, 12 * MS, 12 * MS))
    est = sync.estimate()
    assert est is not None and est.offset_ns == 5 * MS and est.samples == 2


def test_impossible_exchanges_are_rejected() -> None:
    sync = ClockSync()
    assert not sync.add(100, 50, 40, 200)  # server replied before it received
    assert not sync.add(100, 150, 160, 90)  # received before sent
    assert not sync.add(0, 10, 1000, 20)  # server time longer than the round trip
    assert sync.rejected == 3 and sync.estimate() is None
    with pytest.raises(ValueError):
        ClockSync(window=0)


def test_clock_reply_round_trip_and_plain_msgpack() -> None:
    payload = encode_clock_reply(5, 9)
    assert msgpack.unpackb(payload) == {"t1_ns": 5, "t2_ns": 9}
    reply = decode_clock_reply(payload)
    assert (reply.t1_ns, reply.t2_ns) == (5, 9)
    for bad in (
        b"",
        b"\xc1",
        msgpack.packb({"t1_ns": 5}),
        msgpack.packb({"t1_ns": 9, "t2_ns": 5}),
        b"x" * 100,
    ):
        with pytest.raises(ValueError):
            decode_clock_reply(bad)


def test_status_clock_fields_are_validated() -> None:
    ok = Status("r1", 1, 1, "idle", clock_offset_ns=-5 * MS, clock_rtt_ns=300_000, route_age_ns=12)
    assert decode(encode(ok)) == ok
    for bad in (
        Status("r1", 1, 1, "idle", clock_rtt_ns=-2),
        Status("r1", 1, 1, "idle", route_age_ns=-5),
        Status("r1", 1, 1, "idle", clock_offset_ns=-(10**18)),
    ):
        with pytest.raises(DecodeError) as err:
            decode(encode(bad))
        assert err.value.reason == "out_of_range"


# --- real Zenoh on one host ---------------------------------------------------------------------------


# --- the edge and the robot use the offset (in-memory bus) ----------------------------------------------


def test_edge_corrects_pose_age_by_the_reported_offset(crossing: Scenario) -> None:
    bus = MemoryBus()
    edge = EdgeServer(bus.transport(), crossing, EdgeConfig(tasks=False))
    edge.activate()
    robot = bus.transport()
    keys = Keys("demo")
    offset = 40 * MS  # the robot's clock is 40 ms behind the edge's
    try:
        robot.put(
            keys.status("r1"),
            encode(Status("r1", 1, time.time_ns() - offset, "idle", clock_offset_ns=offset, clock_rtt_ns=MS)),
        )
        edge.step()
        for seq in range(1, 6):
            stamp = time.time_ns() - offset  # sent now, on the robot's clock
            robot.put(keys.pose("r1"), encode(Pose("r1", seq, stamp, 1.0, 1.0, 0.0)))
        edge.step()
        snap = edge.snapshot(time.time_ns())
        assert snap["clock"] == {"r1": {"offset_ns": offset, "rtt_ns": MS}}
        age = snap["robots"]["r1"]["pose_age_s"]
        assert age["count"] == 5
        assert 0 <= age["p50"] < 0.01, age  # uncorrected it would read 40 ms
    finally:
        edge.stop()
        robot.close()


def test_robot_reports_route_age_on_the_edge_clock(crossing: Scenario) -> None:
    bus = MemoryBus()
    robot_id = crossing.robots[0].robot_id
    agent = RobotAgent(robot_id, crossing, bus.transport())
    edge = bus.transport()
    offset = -25 * MS  # the edge's clock is 25 ms behind the robot's
    try:
        agent.set_clock(offset, 2 * MS)
        x, y, _ = agent.robot.pose
        stamp = time.time_ns() + offset - 30 * MS  # published 30 ms ago, on the edge's clock
        route = Route(robot_id, 1, stamp, 0, [(x, y), (x + 1.0, y)], released=2, lease_s=3.0)
        edge.put(Keys("demo").route(robot_id), encode(route))
        agent.tick(time.time_ns())
        status = agent.status(time.time_ns())
        assert status.clock_offset_ns == offset and status.clock_rtt_ns == 2 * MS
        assert 30 * MS <= status.route_age_ns < 80 * MS
    finally:
        agent.close()
        edge.close()
