"""A warm standby edge as a process: robots get the standby's routes within 3 s of the primary's SIGKILL."""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field

import pytest

from shared.codec import DecodeError, decode_for_key
from shared.keys import RobotTopic
from shared.messages import Route, Status
from shared.transport import Inbox, Received, ZenohTransport
from tests.support.fleet import KEYS, STARTUP_S, Fleet, wait_for

FAILOVER_BUDGET_S = 3.0


# ---- real processes ---------------------------------------------------------------------------------
@dataclass
class RouteWatch:
    """Every robot's routes (with their receipt time) and latest status, as the test's session sees them."""

    session: ZenohTransport
    routes: list[tuple[int, Route]] = field(default_factory=list)  # (received wall ns, route)
    statuses: dict[str, Status] = field(default_factory=dict)
    _inbox: Inbox[Received] = field(default_factory=Inbox)

    def __post_init__(self) -> None:
        self.session.subscribe(KEYS.all_robots(RobotTopic.ROUTE), self._inbox)
        self.session.subscribe(KEYS.all_robots(RobotTopic.STATUS), self._inbox)

    def poll(self) -> None:
        for sample in self._inbox.drain():
            try:
                msg = decode_for_key(sample.key, sample.payload)
            except DecodeError:
                continue
            if isinstance(msg, Route):
                self.routes.append((sample.received_ns, msg))
            elif isinstance(msg, Status):
                self.statuses[msg.robot_id] = msg

    def until(self, cond: object, timeout_s: float, what: str) -> None:
        def check() -> bool:
            self.poll()
            return bool(cond())  # type: ignore[operator]

        wait_for(check, timeout_s, what, period_s=0.01)


@pytest.mark.timeout(240)
def test_robots_get_the_standbys_routes_within_3_s_of_the_primarys_sigkill(fleet: Fleet) -> None:
    fleet.start_router()
    watch = RouteWatch(fleet.session())
    primary = fleet.start_edge("--no-tasks")
    robots = fleet.start_robots("a", "b")
    fleet.wait_edge(watch.session, alive=("a", "b"))
    standby = fleet.start_edge("--no-tasks", "--standby", "--edge-id", "edge-2", name="standby")
    wait_for(lambda: "standing by" in standby.log_tail(), STARTUP_S, "the standby to start")
    watch.until(
        lambda: watch.routes and (s := watch.statuses.get("b")) is not None and s.mode == "tracking",
        STARTUP_S,
        "b to drive its first route",
    )
    time.sleep(3.0)  # the standby follows at least two route refreshes and passes its grace period
    watch.poll()
    assert "taking over" not in standby.log_tail() and "takes over" not in standby.log_tail()
    old_term = max(r.term for _, r in watch.routes)
    collisions = {rid: s.collisions_obstacle for rid, s in watch.statuses.items()}

    kill_ns = time.time_ns()
    fleet.kill(primary, signal.SIGKILL)
    watch.until(
        lambda: any(r.term > old_term for _, r in watch.routes),
        10.0,
        "a route with the standby's term",
    )
    first_ns, first = next((t, r) for t, r in watch.routes if r.term > old_term)
    failover_s = (first_ns - kill_ns) / 1e9
    print(f"failover: first route with the new term {failover_s * 1e3:.0f} ms after the SIGKILL")
    assert failover_s < FAILOVER_BUDGET_S, failover_s
    watch.until(
        lambda: (s := watch.statuses.get(first.robot_id)) is not None and s.route_seq >= first.seq,
        5.0,
        "the robot to accept the standby's route",
    )
    snap = fleet.metrics(watch.session)
    assert snap is not None and snap["edge"]["edge_id"] == "edge-2" and snap["edge"]["role"] == "active"
    assert snap["edge"]["term"] == first.term
    # b keeps driving on the standby's routes, without collisions
    b0 = watch.statuses["b"].distance_m
    watch.until(
        lambda: watch.statuses["b"].mode == "tracking" and watch.statuses["b"].distance_m > b0 + 0.5,
        15.0,
        "b to drive on the standby's routes",
    )
    watch.until(lambda: len({r.seq for _, r in watch.routes if r.term == first.term}) >= 3, 10.0, "refreshes")
    assert {rid: s.collisions_obstacle for rid, s in watch.statuses.items()} == collisions
    assert all(c == 0 for c in collisions.values())
    fleet.check_alive(robots, standby)
