"""A standby edge (`edgefleet edge --standby`): it follows the active edge's map and routes, takes over
when the active edge's liveliness token goes, and the higher term wins a split brain. In memory on a fake
clock, and with real processes (e2e): the primary SIGKILLed, robots get the standby's routes within 3 s.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from edge_server.fusion import FusedMap
from edge_server.server import EdgeConfig, EdgeServer, PlanningConfig
from robot_agent.agent import RobotAgent
from shared.codec import decode, encode
from shared.keys import Keys, RobotTopic
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Scenario, load_scenario
from shared.membus import MemoryBus, MemoryTransport
from shared.messages import Route
from shared.transport import Inbox, Received
from tests.support.paths import DATA
from tests.support.scans import simulated_scan

TICK_NS = 50_000_000


class Pair:
    """A primary and a standby edge and one agent per scenario robot on one MemoryBus, stepped together
    on a fake clock (the harness of test_edge_server, with two edges)."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.bus = MemoryBus()
        self.now = 10**12
        self.primary_transport = self.bus.transport()
        self.primary: EdgeServer | None = self.edge("edge-1", self.primary_transport)
        self.standby = self.edge("edge-2", self.bus.transport(), standby=True)
        self.others: list[EdgeServer] = []
        self.dead: list[EdgeServer] = []
        self.agents = {
            r.robot_id: RobotAgent(r.robot_id, scenario, self.bus.transport(), seed=i)
            for i, r in enumerate(scenario.robots)
        }
        self.routes: Inbox[Received] = Inbox()
        self.probe = self.bus.transport()
        self.probe.subscribe(Keys("demo").all_robots(RobotTopic.ROUTE), self.routes)

    def edge(
        self, edge_id: str, transport: MemoryTransport, *, standby: bool = False, offset_ns: int = 0
    ) -> EdgeServer:
        cfg = EdgeConfig(
            edge_id=edge_id, tasks=False, planning=PlanningConfig(iterations=60), standby=standby
        )
        edge = EdgeServer(transport, self.scenario, cfg, clock_ns=lambda: self.now + offset_ns)
        edge.activate()
        return edge

    def edges(self) -> list[EdgeServer]:
        return [e for e in (self.primary, self.standby, *self.others) if e is not None]

    def tick(self, *, agents: bool = True) -> None:
        self.now += TICK_NS
        if agents:
            for a in self.agents.values():
                a.tick(self.now)
        for e in self.edges():
            e.step()
            e.wait_planning()  # a planning tick finishes within one tick here

    def step(self, seconds: float) -> None:
        for _ in range(int(seconds * 1e9 / TICK_NS)):
            self.tick()

    def kill_primary(self) -> None:
        """The primary's process is gone: its transport closes (its token disappears)."""
        assert self.primary is not None
        self.primary_transport.close()
        self.dead.append(self.primary)
        self.primary = None

    def drain_routes(self) -> list[Route]:
        return [decode(r.payload, expected=Route) for r in self.routes.drain()]

    def close(self) -> None:
        for e in [*self.edges(), *self.dead]:
            e.stop()
        for a in self.agents.values():
            a.close()
        self.probe.close()


@pytest.fixture
def pair() -> Iterator[Pair]:
    p = Pair(load_scenario(DATA / "crossing.toml"))
    yield p
    p.close()


def test_the_standby_follows_then_takes_over_within_one_pass(pair: Pair) -> None:
    standby, primary = pair.standby, pair.primary
    assert primary is not None
    pair.step(8.0)  # b drives; a sees the crate; full map updates every 2 s
    assert primary.active and not standby.active
    assert standby.edges_alive == {"edge-1"}
    assert standby.snapshot(pair.now)["edge"]["role"] == "standby"
    routes = pair.drain_routes()
    assert routes and all(r.term == primary.term for r in routes)  # the standby sent none
    last_b = [r for r in routes if r.robot_id == "b"][-1]
    followed = standby.plans["b"]
    assert (followed.seq, followed.route_goal_id) == (last_b.seq, last_b.goal_id)
    assert followed.waypoints is not None
    np.testing.assert_allclose(followed.waypoints, np.asarray(last_b.waypoints))
    assert primary.fusion.version > 1
    pair.step(2.1)  # one more full map update after the latest change
    assert standby.fusion.version == primary.fusion.version
    np.testing.assert_array_equal(standby.fusion.discovered_mask(), primary.fusion.discovered_mask())
    assert not standby.role_handles  # no metrics, clock or token while standing by

    old_term = primary.term
    pair.drain_routes()
    pair.kill_primary()
    pair.tick(agents=False)  # one loop pass of the standby, nothing else
    assert standby.active and standby.term > old_term
    assert standby.snapshot(pair.now)["edge"]["role"] == "active"
    takeover = [r for r in pair.drain_routes() if r.robot_id == "b"]
    assert takeover and takeover[0].term == standby.term  # re-sent in the pass that saw the token go
    assert takeover[0].goal_id == last_b.goal_id
    pair.step(0.2)
    b = pair.agents["b"]
    assert b.routes.last_order is not None and b.routes.last_order[0] == standby.term  # accepted
    # it plans normally from then on: b reaches its goal on the standby's routes
    for _ in range(60):
        pair.step(1.0)
        if b.routes.goals_reached:
            break
    assert b.routes.goals_reached == 1 and standby.plans["b"].goals_reached == 1
    assert all(a.collisions_obstacle == 0 for a in pair.agents.values())


def test_a_returning_old_primary_is_rejected_and_steps_down(pair: Pair) -> None:
    pair.step(4.0)
    assert pair.primary is not None
    old_term = pair.primary.term
    pair.kill_primary()
    pair.step(1.0)
    standby, b = pair.standby, pair.agents["b"]
    assert standby.active
    accepted = b.routes.last_order
    assert accepted is not None and accepted[0] == standby.term
    # the old primary's late route (a frozen process resumed): lower term, so b rejects it
    rejected = b.routes.routes_rejected
    late = Route("b", 10**6, pair.now, 1, [(4.0, 6.0), (36.0, 6.0)], 2, 3.0, goal_id="b-g0", term=old_term)
    pair.probe.put(Keys("demo").route("b"), encode(late))
    pair.step(0.1)
    assert b.routes.routes_rejected == rejected + 1
    assert (b.routes.last_order or (0, 0))[0] == standby.term  # the standby's, maybe a newer one
    # ... and the old primary's loop comes back too (its clock behind: a lower term); it steps down
    revived = pair.edge("edge-1", pair.bus.transport(), offset_ns=-5 * 10**9)
    pair.others.append(revived)
    assert revived.term < standby.term
    pair.step(2.0)
    assert not revived.active and standby.active
    assert revived.edges_alive == {"edge-2"}
    assert (b.routes.last_order or (0, 0))[0] == standby.term
    pair.drain_routes()
    pair.step(1.5)
    after = pair.drain_routes()
    assert after and all(r.term == standby.term for r in after)  # the stepped-down edge sends nothing


def test_follow_adopts_the_version_and_discovered_cells_of_a_full_update() -> None:
    grid = OccupancyGrid(np.zeros((40, 40), dtype=np.int8), resolution_m=0.25)
    primary, standby = FusedMap(grid), FusedMap(grid)
    for k in range(3):
        primary.integrate(simulated_scan((3.0, 5.5), stamp_ns=k), received_ns=k)
    primary.update(0)
    assert standby.follow(primary.to_map_update(full=True))
    assert standby.version == primary.version
    np.testing.assert_array_equal(standby.discovered_mask(), primary.discovered_mask())
    assert standby.discovered_obstacles() == primary.discovered_obstacles()
    assert not standby.update(0)  # its own evidence now agrees: no spurious version
    assert not standby.follow(primary.to_map_update(full=True))
    with pytest.raises(ValueError, match="full"):
        standby.follow(primary.to_map_update(full=False, base_version=1))


# ---- real processes ---------------------------------------------------------------------------------
