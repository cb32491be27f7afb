"""Helpers of the bad-input suite: feeding raw payloads to the edge of a `MemFleet`
(tests/support/memfleet.py) and reading its reject table."""

from __future__ import annotations

from typing import Any

from shared.keys import Keys
from shared.messages import Route
from tests.support.memfleet import MemFleet
from tests.support.paths import DATA

CROSSING = DATA / "crossing.toml"
KEYS = Keys("demo")
EDGE_TOPICS = ("pose", "sightings", "status", "goal")


def feed(fleet: MemFleet, key: str, payload: bytes) -> None:
    """Put one raw payload on `key` and let the edge take it in (one loop pass, robots not ticked)."""
    fleet.probe.put(key, payload)
    fleet.edge.step()


def rejected(fleet: MemFleet) -> dict[str, dict[str, int]]:
    """The edge's reject table: {key kind: {reason: count}}."""
    table: dict[str, dict[str, int]] = fleet.edge.metrics.snapshot(fleet.now)["rejected"]
    return table


def reject_count(fleet: MemFleet, kind: str, reason: str) -> int:
    return rejected(fleet).get(kind, {}).get(reason, 0)


def routes_for(fleet: MemFleet, robot_id: str) -> list[Route]:
    """The routes published for `robot_id` since the last call (drains the probe's route inbox)."""
    return fleet.routes_for(robot_id)


def still_serving(fleet: MemFleet, robot_id: str = "a", goal_xy: tuple[float, float] = (30.0, 9.0)) -> Any:
    """Assert the edge still takes a valid pose and answers a valid goal with a route; returns the route."""
    from shared.codec import encode
    from shared.messages import Goal

    before = fleet.edge.registry.record(robot_id).pose
    fleet.step(0.5)
    after = fleet.edge.registry.record(robot_id).pose
    assert after is not None and (before is None or after.seq > before.seq), "the registry took no new pose"
    routes_for(fleet, robot_id)
    goal = Goal(robot_id, "after-the-flood", fleet.now, *goal_xy)
    fleet.probe.put(KEYS.goal(robot_id), encode(goal))
    fleet.step(2.0)
    got = [r for r in routes_for(fleet, robot_id) if r.goal_id == "after-the-flood"]
    assert got, "a valid goal got no route after the bad input"
    return got[-1]
