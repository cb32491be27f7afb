"""The shipped scenarios: each loads, every station is reachable from the first robot's start at the
default robot radius (the exact any-angle planner), and 50 robots find start cells apart."""

from __future__ import annotations

import itertools
import math

import pytest

from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from robot_agent.agent_cli import robot_ids
from robot_agent.fleet import starts_by_id
from shared.maps.scenario import DEFAULT_ROBOT_RADIUS_M, load_scenario
from tests.support.paths import ROOT

SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))


def test_the_scenarios_are_found() -> None:
    assert {p.stem for p in SCENARIOS} >= {"warehouse-small", "warehouse-large", "warehouse-narrow"}


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_every_station_is_reachable_from_the_first_start(path: object) -> None:
    scenario = load_scenario(path)  # type: ignore[arg-type]
    world = PlanningWorld(scenario.grid, robot_radius_m=DEFAULT_ROBOT_RADIUS_M)
    start = scenario.robots[0].start[:2]
    problems = [PlanProblem(start, s.position) for s in scenario.stations]
    results = make_planner("visibility").plan(world, problems)
    unreachable = [s.name for s, r in zip(scenario.stations, results, strict=True) if not r.ok]
    assert not unreachable


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_fifty_robots_get_start_cells_two_metres_apart(path: object) -> None:
    scenario = load_scenario(path)  # type: ignore[arg-type]
    starts = starts_by_id(scenario, robot_ids(scenario, ids=None, count=50))
    listed = {r.robot_id for r in scenario.robots}
    gaps = [
        math.dist(a[:2], b[:2])
        for (ia, a), (ib, b) in itertools.combinations(starts.items(), 2)
        if not (ia in listed and ib in listed)
    ]
    assert min(gaps) >= 2.0
