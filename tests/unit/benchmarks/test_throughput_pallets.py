"""The throughput bench's pallets: hidden boxes on free floor, away from the stations, never cutting a
station off, the same for a seed; written into a scenario copy that loads."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.throughput_pallets import PALLET_M, pallet, pallet_positions, pallet_scenario
from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from shared.maps.scenario import load_scenario
from tests.support.paths import ROOT

NARROW = ROOT / "scenarios" / "warehouse-narrow.toml"


def test_pallets_stand_on_free_floor_away_from_stations_and_spots_and_cut_none_off() -> None:
    scenario = load_scenario(NARROW)
    centres = pallet_positions(scenario, 8, seed=3)
    assert len(centres) == 8 and centres == pallet_positions(scenario, 8, seed=3)
    assert centres != pallet_positions(scenario, 8, seed=4)
    plain = PlanningWorld(scenario.grid)
    for c in centres:
        corners = np.array(pallet(c).vertices)
        assert plain.points_free(corners).all()  # on the floor, not in a shelf or a wall
        assert min(math.dist(c, s.position) for s in (*scenario.stations, *scenario.parking)) >= 2.0
    # every station and parking spot is still reachable from the first station, keeping the safety
    # distance round the pallets
    world = PlanningWorld(scenario.grid, robot_radius_m=0.55, extra_obstacles=[pallet(c) for c in centres])
    first = scenario.stations[0].position
    problems = [PlanProblem(first, s.position) for s in (*scenario.stations[1:], *scenario.parking)]
    assert all(r.ok for r in make_planner("repair").plan(world, problems))


def test_the_copy_loads_with_its_pallets_hidden(tmp_path: Path) -> None:
    out = pallet_scenario(NARROW, 4, tmp_path, seed=1)
    copy, original = load_scenario(out), load_scenario(NARROW)
    assert out.parent == tmp_path and len(copy.hidden_obstacles) == 4
    assert np.array_equal(copy.grid.occupancy, original.grid.occupancy)  # the map does not know them
    assert [s.position for s in copy.stations] == [s.position for s in original.stations]
    x0, y0, x1, y1 = copy.hidden_obstacles[0].bounds()
    assert (x1 - x0, y1 - y0) == (pytest.approx(PALLET_M), pytest.approx(PALLET_M))
    assert pallet_scenario(NARROW, 0, tmp_path) == NARROW  # none: the scenario itself


def test_a_floor_without_room_says_so() -> None:
    with pytest.raises(ValueError, match="no room for pallet"):
        pallet_positions(load_scenario(ROOT / "scenarios" / "warehouse-small.toml"), 200)
