"""The edge's planning ticks in a worker process plan the in-memory fleet's routes (the unit layer's
edge tests with the planner out of process)."""

from __future__ import annotations

from edge_server.config import PlanningConfig
from shared.codec import decode
from shared.maps.scenario import load_scenario
from shared.messages import Route
from tests.support.memfleet import MemFleet
from tests.support.paths import DATA


def _routes_of(fleet: MemFleet, robot_id: str) -> list[Route]:
    out = []
    for r in fleet.routes.drain():
        msg = decode(r.payload, expected=Route)
        if msg.robot_id == robot_id:
            out.append(msg)
    return out


def test_the_planner_worker_process_plans_the_fleets_routes() -> None:
    """With `PlanningConfig.process` the planning ticks run in a child process (edge_server.planner_worker):
    robot b still gets its route from a planning tick, valid on the map, and drives it."""
    planning = PlanningConfig(iterations=60, process=True)
    fleet = MemFleet(load_scenario(DATA / "crossing.toml"), tasks=False, planning=planning)
    try:
        worker = fleet.edge.parts.planner_runner.worker
        assert worker is not None
        worker.pid.result(timeout=60)  # started with the edge
        fleet.step(1.0)
        routes = _routes_of(fleet, "b")
        assert routes, "b got no route"
        world = fleet.edge.fusion.planning_world(fleet.edge.radius_m)
        assert world.path_valid(fleet.edge.plans["b"].waypoints)
        assert fleet.edge.metrics.snapshot(fleet.now)["plan_batch"]["count"] >= 1
        start = fleet.agents["b"].robot.pose
        fleet.step(2.0)
        assert fleet.agents["b"].robot.pose[0] > start[0] + 0.3  # driving east along it
    finally:
        fleet.close()
