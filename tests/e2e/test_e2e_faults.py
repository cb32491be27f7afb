"""End to end, real processes: faults (issue 4, "What it must show").

A robot process killed disappears from the edge's registry; the edge killed and restarted: the robots hold
safely, then resume with the new edge's routes; a malformed message on every key the edge or a robot
subscribes to is counted and dropped while the fleet keeps running.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import msgspec
import pytest

from shared.codec import MAX_PAYLOAD_BYTES, DecodeError, decode_for_key, encode
from shared.keys import RobotTopic
from shared.messages import Goal, Message, Pose, Route, Sightings, Status
from shared.transport import Inbox, Publisher, Received, ZenohTransport
from tests.support.fleet import KEYS, STARTUP_S, Fleet, wait_for

pytestmark = pytest.mark.timeout(180)

ROBOT_LINK_LEASE_S = 1.5  # what `edgefleet robot` announces (agent_cli.LINK_LEASE_S)
EDGE_LEASE_S = 1.5  # the route lease the edge under test hands out


@dataclass
class Watch:
    """The latest pose and status of every robot, and b's routes, as the test's own session sees them."""

    session: ZenohTransport
    poses: dict[str, Pose] = field(default_factory=dict)
    statuses: dict[str, Status] = field(default_factory=dict)
    routes: list[Route] = field(default_factory=list)
    pose_count: int = 0
    _inbox: Inbox[Received] = field(default_factory=Inbox)

    def __post_init__(self) -> None:
        for key in (KEYS.all_robots(RobotTopic.POSE), KEYS.all_robots(RobotTopic.STATUS), KEYS.route("b")):
            self.session.subscribe(key, self._inbox)

    def poll(self) -> None:
        for sample in self._inbox.drain():
            try:  # the test's own malformed puts come back to it too
                msg = decode_for_key(sample.key, sample.payload)
            except DecodeError:
                continue
            match msg:
                case Pose():
                    self.poses[msg.robot_id] = msg
                    self.pose_count += 1
                case Status():
                    self.statuses[msg.robot_id] = msg
                case Route():
                    self.routes.append(msg)

    def mode(self, robot_id: str) -> str | None:
        status = self.statuses.get(robot_id)
        return None if status is None else status.mode

    def speed_mps(self, robot_id: str) -> float | None:
        pose = self.poses.get(robot_id)
        return None if pose is None else abs(pose.speed_mps)

    def until(self, cond: Callable[[], object], timeout_s: float, what: str) -> None:
        def check() -> bool:
            self.poll()
            return bool(cond())

        wait_for(check, timeout_s, what)


@pytest.fixture
def watch(fleet: Fleet) -> Iterator[Watch]:
    fleet.start_router()
    yield Watch(fleet.session())


def test_killed_robot_process_disappears_from_the_registry(fleet: Fleet, watch: Watch) -> None:
    fleet.start_edge("--no-tasks")
    robot_a = fleet.start_robots("a")
    robot_b = fleet.start_robots("b")
    fleet.wait_edge(watch.session, alive=("a", "b"))

    fleet.kill(robot_a, signal.SIGKILL)
    t_kill = time.monotonic()
    timeout_s = 4 * ROBOT_LINK_LEASE_S + 3.0  # the TCP link closes at once; the lease bounds a frozen one

    def a_gone() -> bool:
        snap = fleet.metrics(watch.session)
        return snap is not None and snap["fleet"]["alive"] == ["b"]

    wait_for(a_gone, timeout_s, "a to leave the edge's registry", period_s=0.2)
    gone_after_s = time.monotonic() - t_kill
    snap = fleet.metrics(watch.session)
    assert snap is not None and "a" in snap["fleet"]["known"], snap  # gone, not forgotten
    fleet.check_alive(robot_b, *(p for p in fleet.procs if p.name in ("router", "edge")))
    assert gone_after_s < timeout_s


def test_edge_killed_robots_hold_then_resume_with_the_restarted_edges_routes(
    fleet: Fleet, watch: Watch
) -> None:
    edge_args = ("--no-tasks", "--lease-s", str(EDGE_LEASE_S))
    edge = fleet.start_edge(*edge_args)
    robots = fleet.start_robots("a", "b")
    fleet.wait_edge(watch.session, alive=("a", "b"))
    watch.until(
        lambda: watch.routes and watch.mode("b") == "tracking" and (watch.speed_mps("b") or 0) > 0.2,
        STARTUP_S,
        "b to drive its first route",
    )
    old_term = watch.routes[-1].term
    collisions = {rid: s.collisions_obstacle for rid, s in watch.statuses.items()}

    fleet.kill(edge, signal.SIGKILL)
    routes_before = len(watch.routes)
    # b finishes the released part of its lease with its own behaviours, then holds
    release_s = 6.0 / 0.5  # RouteConfig.release_horizon_m at the cruise speed
    watch.until(
        lambda: watch.mode("b") == "holding" and watch.speed_mps("b") == 0.0,
        EDGE_LEASE_S + release_s + 15.0,
        "b to hold after its lease ran out",
    )
    assert len(watch.routes) == routes_before  # nobody else sent b routes
    held = watch.poses["b"]
    t_hold = time.monotonic()
    watch.until(lambda: time.monotonic() - t_hold > 2.0, 5.0, "2 s of holding")
    still = watch.poses["b"]
    assert still.seq > held.seq, "b stopped publishing poses while the edge was down"
    assert math.hypot(still.x_m - held.x_m, still.y_m - held.y_m) < 0.05, (held, still)
    assert watch.statuses["b"].mode == "holding"
    assert watch.statuses["a"].mode in ("idle", "holding")
    assert {rid: s.collisions_obstacle for rid, s in watch.statuses.items()} == collisions

    fleet.start_edge(*edge_args)
    watch.until(
        lambda: any(r.term > old_term for r in watch.routes[routes_before:]),
        STARTUP_S,
        "a route from the restarted edge",
    )
    new = next(r for r in watch.routes[routes_before:] if r.term > old_term)
    watch.until(
        lambda: (
            watch.statuses["b"].mode == "tracking"
            and math.hypot(watch.poses["b"].x_m - still.x_m, watch.poses["b"].y_m - still.y_m) > 0.5
        ),
        30.0,
        "b to drive again on the new edge's route",
    )
    assert watch.statuses["b"].route_seq >= new.seq
    assert {rid: s.collisions_obstacle for rid, s in watch.statuses.items()} == collisions
    fleet.check_alive(robots)


def _bad_payloads(kind: str, key_robot: str, other_robot: str) -> dict[str, bytes]:
    """One payload per way of being wrong for a key of `kind` ("pose", "route", ...) of `key_robot`, keyed by
    the reject reason the receiver must count."""
    now = time.time_ns()
    nan = float("nan")

    def message(robot_id: str, *, finite: bool = True) -> Message:
        v = 1.0 if finite else nan
        match kind:
            case "pose":
                return Pose(robot_id, 1, now, v, 1.0, 0.0)
            case "sightings":
                return Sightings(robot_id, 1, now, 1.0, 1.0, hits=[(v, 2.0)])
            case "status":
                return Status(robot_id, 1, now, "idle", progress_m=v)
            case "goal":
                return Goal(robot_id, "bad-goal", now, v, 1.0)
            case "route":
                return Route(robot_id, 1, now, 1, [(1.0, 1.0), (v, 2.0)], 2, 3.0, term=2**62)
        raise AssertionError(kind)

    other_type: Message = (
        Goal(key_robot, "x", now, 1.0, 1.0) if kind == "pose" else Pose(key_robot, 1, now, 1, 1, 0)
    )
    return {
        "malformed": b"\xc1 not msgpack \xff\x00",
        "schema": msgspec.msgpack.encode({"type": kind, "robot_id": key_robot}),
        "wrong_type": encode(other_type),
        "id_mismatch": encode(message(other_robot)),
        "not_finite": encode(message(key_robot, finite=False)),
        "oversize": b"\x00" * (MAX_PAYLOAD_BYTES + 1),
    }


def _rejected(snap: dict[str, Any], kind: str) -> dict[str, int]:
    table = snap["rejected"]
    assert isinstance(table, dict)
    return dict(table.get(kind, {}))


def test_malformed_messages_on_every_subscribed_key_are_counted_and_dropped(
    fleet: Fleet, watch: Watch
) -> None:
    fleet.start_edge("--no-tasks")
    robots = fleet.start_robots("a", "b")
    fleet.wait_edge(watch.session, alive=("a", "b"))
    watch.until(lambda: watch.routes and {"a", "b"} <= set(watch.statuses), STARTUP_S, "b's route")
    before = fleet.metrics(watch.session)
    assert before is not None
    rejected_before = {rid: s.payloads_rejected for rid, s in watch.statuses.items()}

    # Sent reliably (a publisher that waits under congestion): a plain put may be dropped on the way,
    # as one of the 1 MiB payloads was once on a loaded CI machine, and then the edge cannot count it.
    publishers: dict[str, Publisher] = {}

    def put(key: str, payload: bytes) -> None:
        if key not in publishers:
            publishers[key] = watch.session.publisher(key)
        publishers[key].put(payload)

    sent: dict[str, dict[str, bytes]] = {}
    for kind in ("pose", "sightings", "status", "goal"):  # what the edge subscribes to, for robot a
        sent[kind] = _bad_payloads(kind, "a", "b")
        for payload in sent[kind].values():
            put(KEYS.robot("a", RobotTopic(kind)), payload)
            time.sleep(0.02)
    for payload in _bad_payloads("route", "b", "a").values():  # b's own route key
        put(KEYS.route("b"), payload)
        time.sleep(0.02)
    for payload in _bad_payloads("pose", "ghost", "a").values():  # another robot's pose, for a and b
        put(KEYS.pose("ghost"), payload)
        time.sleep(0.02)
    n_bad = len(sent["pose"])
    t_sent = time.monotonic()
    routes_sent = len(watch.routes)
    poses_sent = watch.pose_count

    def edge_counted() -> dict[str, Any] | None:
        snap = fleet.metrics(watch.session)
        if snap is None:
            return None
        for kind, payloads in sent.items():
            extra = 1 if kind == "pose" else 0  # ... the ghost's poses land on the pose kind too
            got, was = _rejected(snap, kind), _rejected(before, kind)
            if any(got.get(r, 0) < was.get(r, 0) + 1 + extra for r in payloads):
                return None
        return snap

    snap = wait_for(
        edge_counted, 20.0, "the edge to count every bad payload by key kind and reason", period_s=0.3
    )
    assert snap["rejected_total"] >= before["rejected_total"] + 4 * n_bad + n_bad

    # a: the ghost's bad poses; b: those and its bad routes
    watch.until(
        lambda: (
            watch.statuses["a"].payloads_rejected >= rejected_before["a"] + n_bad
            and watch.statuses["b"].payloads_rejected >= rejected_before["b"] + 2 * n_bad
        ),
        20.0,
        "the robots to count the bad payloads they were sent",
    )
    # ... and the fleet keeps running: poses and routes keep coming, every process is alive
    watch.until(
        lambda: watch.pose_count > poses_sent + 40 and len(watch.routes) > routes_sent + 1,
        20.0,
        "poses and routes after the bad payloads",
    )
    assert watch.routes[-1].term < 2**62  # the bogus route did not take over
    assert time.monotonic() - t_sent < 60
    after = fleet.metrics(watch.session)  # the edge still serves, and both robots are still registered
    assert after is not None and set(after["fleet"]["alive"]) == {"a", "b"}, after
    fleet.check_alive()
    assert robots.alive()
