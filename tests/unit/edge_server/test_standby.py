"""A standby edge (`edgefleet edge --standby`): it follows the active edge's map and routes, takes over
when the active edge's liveliness token goes, and the higher term wins a split brain. In memory on a fake
clock, and with real processes (e2e): the primary SIGKILLed, robots get the standby's routes within 3 s.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from edge_server.fusion import FusedMap
from edge_server.server import EdgeServer
from shared.codec import encode
from shared.keys import Keys
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import load_scenario
from shared.messages import Route
from tests.support.memfleet import MemFleet
from tests.support.paths import DATA
from tests.support.scans import simulated_scan


def _pair() -> tuple[MemFleet, EdgeServer, EdgeServer]:
    """A primary and a standby edge (and one agent per scenario robot) on one in-memory bus."""
    fleet = MemFleet(load_scenario(DATA / "crossing.toml"), edge_id="edge-1", tasks=False)
    standby = fleet.add_edge(edge_id="edge-2", tasks=False, standby=True)
    return fleet, fleet.edge, standby


@pytest.fixture
def pair() -> Iterator[tuple[MemFleet, EdgeServer, EdgeServer]]:
    fleet, primary, standby = _pair()
    yield fleet, primary, standby
    fleet.close()


def test_the_standby_follows_then_takes_over_within_one_pass(
    pair: tuple[MemFleet, EdgeServer, EdgeServer],
) -> None:
    fleet, primary, standby = pair
    fleet.step(8.0)  # b drives; a sees the crate; full map updates every 2 s
    assert primary.active and not standby.active
    assert standby.edges_alive == {"edge-1"}
    assert standby.snapshot(fleet.now)["edge"]["role"] == "standby"
    routes = fleet.drain_routes()
    assert routes and all(r.term == primary.term for r in routes)  # the standby sent none
    last_b = [r for r in routes if r.robot_id == "b"][-1]
    followed = standby.plans["b"]
    assert (followed.seq, followed.route_goal_id) == (last_b.seq, last_b.goal_id)
    assert followed.waypoints is not None
    np.testing.assert_allclose(followed.waypoints, np.asarray(last_b.waypoints))
    assert primary.fusion.version > 1
    fleet.step(2.1)  # one more full map update after the latest change
    assert standby.fusion.version == primary.fusion.version
    np.testing.assert_array_equal(standby.fusion.discovered_mask(), primary.fusion.discovered_mask())
    assert not standby.role_handles  # no metrics, clock or token while standing by

    old_term = primary.term
    fleet.drain_routes()
    fleet.kill_edge(primary)
    fleet.tick(agents=False)  # one loop pass of the standby, nothing else
    assert standby.active and standby.term > old_term
    assert standby.snapshot(fleet.now)["edge"]["role"] == "active"
    takeover = fleet.routes_for("b")
    assert takeover and takeover[0].term == standby.term  # re-sent in the pass that saw the token go
    assert takeover[0].goal_id == last_b.goal_id
    fleet.step(0.2)
    b = fleet.agents["b"]
    assert b.routes.last_order is not None and b.routes.last_order[0] == standby.term  # accepted
    # it plans normally from then on: b reaches its goal on the standby's routes
    for _ in range(60):
        fleet.step(1.0)
        if b.routes.goals_reached:
            break
    assert b.routes.goals_reached == 1 and standby.plans["b"].goals_reached == 1
    assert all(a.collisions_obstacle == 0 for a in fleet.agents.values())


def test_a_returning_old_primary_is_rejected_and_steps_down(
    pair: tuple[MemFleet, EdgeServer, EdgeServer],
) -> None:
    fleet, primary, standby = pair
    fleet.step(4.0)
    old_term = primary.term
    fleet.kill_edge(primary)
    fleet.step(1.0)
    b = fleet.agents["b"]
    assert standby.active
    accepted = b.routes.last_order
    assert accepted is not None and accepted[0] == standby.term
    # the old primary's late route (a frozen process resumed): lower term, so b rejects it
    rejected = b.routes.routes_rejected
    late = Route("b", 10**6, fleet.now, 1, [(4.0, 6.0), (36.0, 6.0)], 2, 3.0, goal_id="b-g0", term=old_term)
    fleet.probe.put(Keys("demo").route("b"), encode(late))
    fleet.step(0.1)
    assert b.routes.routes_rejected == rejected + 1
    assert (b.routes.last_order or (0, 0))[0] == standby.term  # the standby's, maybe a newer one
    # ... and the old primary's loop comes back too (its clock behind: a lower term); it steps down
    revived = fleet.add_edge(edge_id="edge-1", tasks=False, offset_ns=-5 * 10**9)
    assert revived.term < standby.term
    fleet.step(2.0)
    assert not revived.active and standby.active
    assert revived.edges_alive == {"edge-2"}
    assert (b.routes.last_order or (0, 0))[0] == standby.term
    fleet.drain_routes()
    fleet.step(1.5)
    after = fleet.drain_routes()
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
