"""The planning ticks in a worker process (edge_server.planner_worker): the same plans as in the
loop's process, below its CPU priority, holding while the loop repairs, and replaced when it dies."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import numpy as np
import pytest

from edge_server.planner_worker import PlannerWorker
from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from shared.maps.scenario import Scenario, load_scenario
from tests.support.paths import DATA

TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def crossing() -> Scenario:
    return load_scenario(DATA / "crossing.toml")


@pytest.fixture(scope="module")
def worker(crossing: Scenario) -> Iterator[PlannerWorker]:
    w = PlannerWorker("astar", crossing.grid, nice=5, threads=1)
    try:
        yield w
    finally:
        w.shutdown()


def _world(scenario: Scenario) -> PlanningWorld:
    # the fused map's world of a version: the base grid's world plus the crate a robot discovered
    base = PlanningWorld(scenario.grid, robot_radius_m=0.25)
    return base.with_obstacles(scenario.hidden_obstacles)


def test_the_worker_plans_what_the_loop_would_on_the_same_map_version(
    worker: PlannerWorker, crossing: Scenario
) -> None:
    world = _world(crossing)
    problems = [PlanProblem((4.0, 6.0), (36.0, 6.0)), PlanProblem((4.0, 3.0), (36.0, 9.0))]
    got = worker.submit(world, 7, problems, max_iterations=None, time_budget_s=None, seed=0)
    results = got.result(timeout=TIMEOUT_S)
    here = make_planner("astar").plan(world, problems)
    for remote, local in zip(results, here, strict=True):
        assert remote.ok and local.ok
        assert np.allclose(remote.waypoints, local.waypoints)
        assert world.path_valid(remote.waypoints)  # round the crate, which only the version holds
    plain = PlanningWorld(crossing.grid, robot_radius_m=0.25)
    straight = make_planner("astar").plan(plain, problems[:1])[0]
    assert not world.path_valid(straight.waypoints)  # the crate mattered: it came with the version


def test_the_worker_runs_below_the_loops_priority(worker: PlannerWorker) -> None:
    pid = worker.pid.result(timeout=TIMEOUT_S)
    assert pid != os.getpid()
    assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0) + 5


def test_the_worker_ignores_sigint_which_ctrl_c_sends_the_whole_group(
    worker: PlannerWorker, crossing: Scenario
) -> None:
    os.kill(worker.pid.result(timeout=TIMEOUT_S), signal.SIGINT)
    problem = [PlanProblem((4.0, 6.0), (36.0, 6.0))]
    fut = worker.submit(_world(crossing), 8, problem, max_iterations=None, time_budget_s=None, seed=0)
    [res] = fut.result(timeout=TIMEOUT_S)
    assert res.ok  # the same worker, still planning: the edge stops it with shutdown(), not the signal
