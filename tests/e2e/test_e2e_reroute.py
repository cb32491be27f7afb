"""End to end, real processes: a hidden obstacle that robot a sights reroutes robot b, which never saw it,
before b gets near it (issue 4, "What it must show").

tests/data/crossing.toml: b's scenario goal lies straight across a crate that is not on the map; a stands
within sensor range of the crate and has no goal (the edge runs with --no-tasks). The test watches, with
its own Zenoh session, b's route key, b's poses and b's sightings.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from shared.codec import decode_for_key
from shared.geometry import ConvexPolygon
from shared.maps.scenario import load_scenario
from shared.messages import Pose, Route, Sightings
from shared.transport import Inbox, Received
from tests.support.fleet import CROSSING, KEYS, STARTUP_S, Fleet, wait_for

pytestmark = pytest.mark.timeout(180)

# The robots' default sensor (180 beams, 2° apart). At 64 beams (5.6°) a saw the crate's faces as a few
# scattered points, 0.4-0.5 m apart at 4-5 m, and the fused map got holes the planner slipped through.
SENSOR = ("--sensor-beams", "180")
SEEN_MARGIN_M = 0.1  # a hit this close to the crate (sensor noise is 1 cm) means the robot saw it
MIN_CLEARANCE_M = 2.0  # b must still be farther than this from the crate when the new route arrives
REROUTE_S = 60.0


def _crosses(obstacle: ConvexPolygon, waypoints: list[tuple[float, float]]) -> bool:
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if len(w) < 2:
        return bool(obstacle.contains(w).any())
    return bool(obstacle.segments_intersect(w[:-1], w[1:]).any())


def test_hidden_obstacle_seen_by_a_reroutes_b_before_b_reaches_it(fleet: Fleet) -> None:
    scenario = load_scenario(CROSSING)
    (crate,) = scenario.hidden_obstacles
    assert isinstance(crate, ConvexPolygon)
    b = scenario.robot("b")
    assert b.goal is not None
    blocked_for_b = crate.inflated(b.radius_m)
    seen_zone = crate.inflated(SEEN_MARGIN_M)

    fleet.start_router()
    # a's process starts now but is held after its imports: a joins only once b has its first route, and
    # then within a fraction of a second. A cold start at that moment took tens of seconds on a loaded
    # 2-core CI machine, long enough for b to drive up to the crate and see it first.
    robot_a = fleet.start_robots("a", args=SENSOR, held=True)
    watch = fleet.session()
    routes: Inbox[Received] = Inbox()
    poses: Inbox[Received] = Inbox()
    sightings: Inbox[Received] = Inbox()
    watch.subscribe(KEYS.route("b"), routes)
    watch.subscribe(KEYS.pose("b"), poses)
    watch.subscribe(KEYS.sightings("b"), sightings)
    fleet.start_edge("--no-tasks")
    fleet.start_robots("b", args=SENSOR)

    def next_route() -> Route | None:
        for sample in routes.drain():
            msg = decode_for_key(sample.key, sample.payload)
            assert isinstance(msg, Route)
            return msg
        return None

    first = wait_for(next_route, STARTUP_S, "b's first route")
    assert first.goal_id, first
    assert np.allclose(first.waypoints[-1], b.goal, atol=0.05), first.waypoints[-1]
    assert _crosses(blocked_for_b, first.waypoints), f"b's first route does not cross the crate: {first}"

    robot_a.release()  # only now: b's first route was planned without a's evidence
    released = time.monotonic()
    b_pose: Pose | None = None
    deadline = time.monotonic() + STARTUP_S + REROUTE_S
    avoiding: Route | None = None
    while avoiding is None:
        assert time.monotonic() < deadline, f"no route of b avoiding the crate in time\n{fleet.logs()}"
        fleet.check_alive()
        for sample in sightings.drain():
            sight = decode_for_key(sample.key, sample.payload)
            assert isinstance(sight, Sightings)
            hits = np.asarray(sight.hits, dtype=float).reshape(-1, 2)
            seen = hits[seen_zone.contains(hits, tol_m=0.0)] if len(hits) else hits
            assert not len(seen), (
                f"b itself saw the crate at {seen.tolist()} before it was rerouted, "
                f"{time.monotonic() - released:.1f} s after a was released\n{fleet.logs()}"
            )
        for sample in poses.drain():
            pose = decode_for_key(sample.key, sample.payload)
            assert isinstance(pose, Pose)
            b_pose = pose
        for sample in routes.drain():
            route = decode_for_key(sample.key, sample.payload)
            assert isinstance(route, Route)
            assert (route.term, route.seq) > (first.term, first.seq)
            if route.map_version > first.map_version and not _crosses(blocked_for_b, route.waypoints):
                avoiding = route
                break
        time.sleep(0.05)

    assert b_pose is not None
    gap_m = float(crate.signed_distance([(b_pose.x_m, b_pose.y_m)])[0])
    assert gap_m > MIN_CLEARANCE_M, f"b was only {gap_m:.2f} m from the crate when rerouted"
    assert avoiding.goal_id == first.goal_id
    assert np.allclose(avoiding.waypoints[-1], b.goal, atol=0.05), avoiding.waypoints[-1]
    # the route starts where b is: it is a route for b's way on, not a stale one
    assert np.hypot(avoiding.waypoints[0][0] - b_pose.x_m, avoiding.waypoints[0][1] - b_pose.y_m) < 1.5

    # the edge refreshes the snapshot it serves once a second: the quick repair can be faster than that
    def discovered() -> bool:
        snap = fleet.metrics(watch)
        return snap is not None and snap["fleet"]["discovered_obstacles"] > 0

    wait_for(discovered, 5.0, "the discovered crate in the edge's metrics")
