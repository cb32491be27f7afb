"""The chaos suite's ground truth on its own, without processes: lease overruns, contacts with a parked
robot, and the released part's end (edgefleet.chaos_scenarios)."""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any

import pytest

from edgefleet.chaos import ChaosSettings, run_chaos
from edgefleet.chaos_scenarios import GroundTruth, beyond_end_m
from shared.messages import Message, Pose, Route, Status
from shared.transport import Received

S = 1_000_000_000


@dataclass
class FakeMonitor:
    """What GroundTruth reads of a FleetMonitor."""

    ids: list[str]
    routes: dict[str, collections.deque[tuple[int, Route]]] = field(default_factory=dict)
    status: dict[str, Status] = field(default_factory=dict)
    listeners: list[Any] = field(default_factory=list)

    def add_listener(self, listener: Any) -> None:
        self.listeners.append(listener)

    def feed(self, msg: Message, at_ns: int) -> None:
        if isinstance(msg, Route):
            self.routes.setdefault(msg.robot_id, collections.deque()).append((at_ns, msg))
        if isinstance(msg, Status):
            self.status[msg.robot_id] = msg
        for listener in self.listeners:
            listener(msg, Received("k", b"", at_ns))


def _route(seq: int, *, lease_s: float = 3.0) -> Route:
    # released: (0, 0) -> (4, 0); the rest (to (8, 0)) is not released yet
    return Route("a", seq, 0, 1, [(0.0, 0.0), (4.0, 0.0), (8.0, 0.0)], 2, lease_s, term=5)


def _drive(mon: FakeMonitor, xs: list[float], *, t0_ns: int, speed_mps: float = 0.5) -> int:
    t = t0_ns
    for k, x in enumerate(xs):
        t = t0_ns + k * S // 10
        mon.feed(Pose("a", k + 1, t, x, 0.0, 0.0, speed_mps=speed_mps), t)
    return t


def _truth(ids: list[str]) -> tuple[FakeMonitor, GroundTruth]:
    mon = FakeMonitor(ids)
    return mon, GroundTruth(mon, {}, robots={})  # type: ignore[arg-type]


def test_beyond_end_is_measured_along_the_last_released_segment() -> None:
    route = _route(1)
    assert beyond_end_m(route, 4.5, 0.0) == pytest.approx(0.5)
    assert beyond_end_m(route, 3.0, 0.2) == pytest.approx(-1.0)
    assert beyond_end_m(route, 4.0, 3.0) == pytest.approx(0.0)  # beside the end, not past it


def test_driving_past_the_released_end_after_the_lease_is_an_overrun() -> None:
    mon, truth = _truth(["a"])
    mon.feed(Pose("a", 0, 0, 0.0, 0.0, 0.0), 0)
    mon.feed(_route(1), 0)
    mon.feed(Status("a", 1, 0, "tracking", route_seq=1), 1)
    _drive(mon, [3.9, 4.1, 4.2], t0_ns=S)  # within the lease, and not past the end by 0.3 m
    assert truth.overruns == []
    _drive(mon, [4.2, 4.5, 4.9, 5.0], t0_ns=4 * S)  # lease (3 s) over, 0.5-1.0 m past the end
    assert len(truth.overruns) == 1  # one event per route
    assert truth.overruns[0]["robot"] == "a" and truth.overruns[0]["route_seq"] == 1


def test_holding_at_the_released_end_after_the_lease_is_no_overrun() -> None:
    mon, truth = _truth(["a"])
    mon.feed(Pose("a", 0, 0, 0.0, 0.0, 0.0), 0)
    mon.feed(_route(1), 0)
    mon.feed(Status("a", 1, 0, "tracking", route_seq=1), 1)
    _drive(mon, [4.0, 4.1, 4.1], t0_ns=4 * S, speed_mps=0.0)
    assert truth.overruns == []


def test_a_newer_route_delivered_while_the_link_is_up_extends_the_lease() -> None:
    mon, truth = _truth(["a"])
    mon.feed(Pose("a", 0, 0, 0.0, 0.0, 0.0), 0)
    mon.feed(_route(1), 0)
    mon.feed(Status("a", 1, 0, "tracking", route_seq=1), 1)
    t = _drive(mon, [1.0, 2.0, 3.0], t0_ns=2 * S)
    newer = Route("a", 2, 0, 1, [(3.0, 0.0), (8.0, 0.0)], 2, 3.0, term=5)
    mon.feed(newer, t + 1)  # the robot's status naming it comes later: poses right after count
    _drive(mon, [4.5, 5.0], t0_ns=t + S // 20)
    assert truth.overruns == []


def test_a_robot_touching_a_parked_robots_body_is_a_collision() -> None:
    mon, truth = _truth(["a", "b"])
    mon.feed(Pose("b", 1, 0, 5.0, 0.0, 0.0), 0)
    truth.robots["b"].parked = True  # killed: its last pose is where its body stays
    _drive(mon, [3.0, 4.0, 4.7], t0_ns=10 * S)  # long after b's last pose
    assert truth.collisions_robot == 1
    assert truth.min_separation_m < 0


def test_more_robots_than_start_poses_is_refused_before_anything_starts(tmp_path: Any) -> None:
    result = run_chaos(ChaosSettings(scenario="robot-kill", robots=9, log_dir=tmp_path))
    assert "error" in result and "start poses" in result["error"]
