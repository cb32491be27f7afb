"""The bad-input flood over real Zenoh: router and edge as processes, this test as a client. Random
bytes, truncated and oversized payloads and bad messages on every key the edge subscribes to, and
liveliness tokens with bad ids; the edge counts them by reason in its metrics and still serves: a pose
of a robot with a token reaches its registry and a goal gets a route."""

from __future__ import annotations

import math
import random
import time

import pytest
import zenoh

from shared.codec import MAX_PAYLOAD_BYTES, encode
from shared.messages import Goal, Pose, Route
from shared.transport import Inbox, Received
from tests.support.fleet import KEYS, Fleet, wait_for
from tests.support.harness import EDGE_TOPICS

pytestmark = pytest.mark.timeout(180)


def test_the_edge_counts_a_zenoh_flood_by_reason_and_keeps_serving(fleet: Fleet) -> None:
    fleet.start_router()
    fleet.start_edge("--no-tasks")
    client = fleet.session()
    fleet.wait_edge(client)
    rng = random.Random(3)

    def put(key: str, payload: bytes) -> None:
        # blocking, not dropped under congestion: the flood must arrive whole for the exact counts below
        # (a default put may be dropped by the router while the edge is busy, e.g. as it starts up)
        client.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    bad_tokens = [client.declare_token(f"edgefleet/demo/alive/robot/bad{c}id") for c in "+.~"]
    for i in range(300):
        for topic in EDGE_TOPICS:
            key = KEYS.robot(f"x{i}", topic)  # type: ignore[arg-type]
            put(key, b"\xc1" + rng.randbytes(rng.randrange(0, 100)))  # malformed
        put(KEYS.pose("x"), encode(Pose("x", 1, 1, math.nan, 0.0, 0.0))[: rng.randrange(1, 20)])
    put(KEYS.pose("x"), b"\x00" * (MAX_PAYLOAD_BYTES + 1))  # oversize
    now = time.time_ns()  # the edge's clock: messages stamped far from it are refused as bad_stamp
    put(KEYS.pose("x"), encode(Pose("x", 1, now, math.nan, 0.0, 0.0)))  # not_finite
    put(KEYS.goal("x"), encode(Goal("y", "g", now, 5.0, 5.0)))  # id_mismatch
    put(KEYS.status("x"), encode(Route("x", 1, now, 0, [(1.0, 1.0)], 1, 3.0)))  # wrong_type

    def counted() -> dict[str, dict[str, int]] | None:
        snap = fleet.metrics(client)
        table = snap["rejected"] if snap else {}
        pose = table.get("pose", {})
        done = pose.get("malformed", 0) >= 300 and pose.get("oversize") and pose.get("not_finite")
        return table if done and table.get("alive", {}).get("bad_key", 0) >= 3 else None

    table = wait_for(counted, 30, "the edge to count the flood")
    for topic in ("sightings", "status", "goal"):
        assert table[topic]["malformed"] == 300, table
    assert table["goal"]["id_mismatch"] == 1 and table["status"]["wrong_type"] == 1, table
    for token in bad_tokens:
        token.close()

    # still serving: a robot with a token and a pose gets a route to a goal
    routes: Inbox[Received] = Inbox()
    client.subscribe(KEYS.route("probe1"), routes)
    token = client.declare_token(KEYS.alive_robot("probe1"))
    for seq in range(1, 30):
        client.put(KEYS.pose("probe1"), encode(Pose("probe1", seq, time.time_ns(), 5.0, 6.0, 0.0)))
        time.sleep(0.05)
    wait_for(
        lambda: (s := fleet.metrics(client)) is not None and "probe1" in s["fleet"]["alive"],
        20,
        "probe1 alive at the edge",
    )
    client.put(KEYS.goal("probe1"), encode(Goal("probe1", "after-flood", time.time_ns(), 30.0, 6.0)))
    got = wait_for(lambda: routes.drain(), 30, "a route for probe1")
    assert got
    token.close()
    fleet.check_alive()
