"""The planner worker as a real process: it holds while the loop repairs, and a worker that dies is replaced
at the next tick."""

from __future__ import annotations

import os
import signal
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from edge_server.planner_worker import PlannerWorker
from edge_server.planning import PlanningWorld, PlanProblem
from shared.maps.scenario import Scenario, load_scenario
from tests.support.paths import DATA

TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def crossing() -> Scenario:
    return load_scenario(DATA / "crossing.toml")


def _world(scenario: Scenario) -> PlanningWorld:
    # the fused map's world of a version: the base grid's world plus the crate a robot discovered
    base = PlanningWorld(scenario.grid, robot_radius_m=0.25)
    return base.with_obstacles(scenario.hidden_obstacles)


def test_a_held_worker_waits_between_its_iterations_until_released(crossing: Scenario) -> None:
    w = PlannerWorker("sa", crossing.grid, nice=0, threads=1)
    try:
        w.pid.result(timeout=TIMEOUT_S)
        world = _world(crossing)
        w.hold()
        fut = w.submit(
            world, 1, [PlanProblem((4.0, 6.0), (36.0, 6.0))], max_iterations=60, time_budget_s=None, seed=0
        )
        time.sleep(2.0)
        assert not fut.done()  # 60 iterations, each waiting up to 0.5 s while held
        w.release()
        [res] = fut.result(timeout=TIMEOUT_S)
        assert res.ok and world.path_valid(res.waypoints)
    finally:
        w.shutdown()


def test_a_worker_that_dies_is_replaced_at_the_next_tick(crossing: Scenario) -> None:
    w = PlannerWorker("astar", crossing.grid, nice=0, threads=1)
    try:
        os.kill(w.pid.result(timeout=TIMEOUT_S), signal.SIGKILL)
        world = _world(crossing)
        problem = [PlanProblem((4.0, 6.0), (36.0, 6.0))]
        deadline = time.monotonic() + TIMEOUT_S
        results = None
        while results is None and time.monotonic() < deadline:  # the pool notices the death itself
            try:
                results = w.submit(world, 1, problem, max_iterations=None, time_budget_s=None, seed=0).result(
                    timeout=TIMEOUT_S
                )
            except BrokenProcessPool:
                time.sleep(0.1)  # the tick in flight when it died fails; the next one gets a new worker
        assert results is not None and results[0].ok
        assert w.started == 2
    finally:
        w.shutdown()
