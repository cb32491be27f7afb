"""A long flood of bad and unwanted input under fresh robot ids and keys (200k messages, plus tokens that
come and go under fresh ids): the edge's per-robot tables stay within their caps, its traced memory stops
growing after a warm-up, every message is accounted for, and it still serves the real robots."""

from __future__ import annotations

import random
import time
import tracemalloc

import pytest

from edge_server.metrics import OTHER
from shared.codec import encode
from shared.maps.scenario import load_scenario
from shared.messages import Goal, Pose, Status
from shared.transport import PresenceEvent, Received
from tests.support.harness import CROSSING, KEYS, rejected, still_serving
from tests.support.memfleet import MemFleet as Fleet

N_MESSAGES = 200_000
WARM_UP = 50_000
STEP_EVERY = 5_000
TOKEN_EVERY = 20
MAX_GROWTH_BYTES = 3 * 1024 * 1024


def _flood(fleet: Fleet, start: int, stop: int, rng: random.Random) -> None:
    """Messages `start`..`stop` of the flood, handed straight to the edge's inboxes (what its transport
    does with every sample; the bus's key matching would cost most of the time and is not under test)."""
    edge = fleet.edge
    inbox, presence = edge.parts.inboxes.messages, edge.parts.inboxes.presence
    for i in range(start, stop):
        rid = f"f{i}"
        now = time.time_ns()
        match i % 5:
            case 0:  # 0xc1 is never valid MessagePack
                key, payload = KEYS.pose(rid), b"\xc1" + rng.randbytes(rng.randrange(0, 64))
            case 1:
                key, payload = KEYS.pose(rid), encode(Pose(rid, 1, fleet.now, 5.0, 5.0, 0.0))
            case 2:
                key, payload = KEYS.goal(rid), encode(Goal(rid, "g", fleet.now, 5.0, 5.0))
            case 3:
                key, payload = KEYS.status(rid), encode(Status(rid, 1, fleet.now, "idle"))
            case _:
                key, payload = f"edgefleet/demo/robot/bad.{i}/sightings", b"\x90"
        inbox.push(Received(key, payload, now))
        if i % TOKEN_EVERY == 0:  # a robot that comes and goes
            presence.push(PresenceEvent(KEYS.alive_robot(f"t{i}"), True, now))
            presence.push(PresenceEvent(KEYS.alive_robot(f"t{i}"), False, now))
        if i % STEP_EVERY == STEP_EVERY - 1:
            edge.step()
    edge.step()


@pytest.mark.timeout(300)
def test_the_edge_stays_bounded_under_a_flood_of_fresh_ids() -> None:
    fleet = Fleet(load_scenario(CROSSING), tasks=False)
    try:
        fleet.step(0.5)
        rng = random.Random(7)
        t0 = time.perf_counter()
        fleet.edge.step()
        step_before_s = time.perf_counter() - t0
        tracemalloc.start()  # before the warm-up: what it frees later must have been traced
        try:
            _flood(fleet, 0, WARM_UP, rng)
            base, _ = tracemalloc.get_traced_memory()
            _flood(fleet, WARM_UP, N_MESSAGES, rng)
            grown, _ = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        edge, metrics = fleet.edge, fleet.edge.metrics
        cap = edge.registry.max_records
        sizes = metrics.sizes()
        assert len(edge.registry) <= cap
        assert len(edge.plans) <= cap + len(edge.scenario.robots)
        assert len(edge.clock_offsets) <= cap
        assert sizes["robot_ids"] <= metrics.max_robots
        assert sizes["traffic"] <= 4 * (metrics.max_robots + 1)  # pose, status, goal, route per robot
        assert sizes["pose_age"] <= metrics.max_robots
        assert sizes["rejected"] <= metrics.max_reject_causes
        assert edge.registry.evicted > 0  # gone robots made room for new tokens
        assert grown - base < MAX_GROWTH_BYTES, f"traced memory grew {(grown - base) / 1e6:.1f} MB"
        table = rejected(fleet)
        n = N_MESSAGES // 5
        assert table["pose"]["malformed"] == n  # every random payload
        assert table["sightings"]["bad_key"] == n
        assert table["pose"]["registry_full"] >= n - cap  # the registry took the first ids only
        assert table["goal"]["unknown_robot"] >= n - cap
        snap = metrics.snapshot(fleet.now)
        assert OTHER in snap["robots"]  # traffic beyond the cap is counted, in one row
        # every valid message is in the traffic totals, tracked or not
        assert snap["keys"]["status"]["messages"] >= n
        t0 = time.perf_counter()
        edge.step()
        assert time.perf_counter() - t0 < step_before_s + 0.05  # the loop did not slow down
        fleet.routes.drain()
        still_serving(fleet)
    finally:
        fleet.close()
