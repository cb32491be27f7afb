"""Local detours (edge_server.detour): where a detour rejoins its route past a changed area, the bounded
grid search it uses, and detours spliced onto the rest of the route on the crossing floor, whose hidden
crate stands across robot b's straight route."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge_server.detour import DetourJob, LocalDetours, rejoin
from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from edge_server.planning.gridsearch import grid_paths
from shared.maps.scenario import load_scenario
from tests.support.paths import DATA

CRATE_AREA = (19.0 - 0.75, 0.5 - 0.75, 21.0 + 0.75, 6.5 + 0.75)  # the crate's cells, grown as _grown does


def test_a_detour_rejoins_its_route_past_where_it_leaves_the_area() -> None:
    rest = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    after = rejoin(rest, (4.0, -1.0, 6.0, 1.0), past_m=2.0)  # the first segment crosses it, x 4-6
    assert after is not None
    assert after.tolist() == [[8.0, 0.0], [10.0, 0.0], [10.0, 10.0]]  # 2 m past x 6, then the rest
    round_corner = rejoin(rest, (4.0, -1.0, 9.0, 1.0), past_m=3.0)  # leaves at x 9: 1 m, then 2 m up
    assert round_corner is not None and round_corner.tolist() == [[10.0, 2.0], [10.0, 10.0]]
    # the route meets the area twice: it rejoins past the second time
    back = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 3.0], [0.0, 3.0], [0.0, 9.0]])
    later = rejoin(back, (4.0, -1.0, 6.0, 4.0), past_m=1.0)
    assert later is not None and later.tolist() == [[3.0, 3.0], [0.0, 3.0], [0.0, 9.0]]
    # a diagonal whose box meets the area but which misses it: walked from its start
    diagonal = np.array([[0.0, 0.0], [4.0, 4.0]])
    missed = rejoin(diagonal, (0.0, 3.0, 1.0, 4.0), past_m=math.sqrt(2.0))
    assert missed is not None and missed[0].tolist() == pytest.approx([1.0, 1.0])
    assert rejoin(rest, (20.0, 20.0, 21.0, 21.0)) is None  # the route does not come near
    short = rejoin(rest, (9.0, 8.0, 11.0, 9.0), past_m=5.0)  # less than 5 m left: the goal alone
    assert short is not None and short.tolist() == [[10.0, 10.0]]
    assert rejoin(rest[:1], (0.0, 0.0, 1.0, 1.0)) is None


def test_a_bounded_grid_search_finds_what_lies_within_its_limit_and_nothing_beyond() -> None:
    scenario = load_scenario(DATA / "crossing.toml")
    world = PlanningWorld(scenario.grid, robot_radius_m=0.25)
    near, far = PlanProblem((4.0, 6.0), (8.0, 6.0)), PlanProblem((4.0, 6.0), (36.0, 6.0))
    [full_near, full_far] = grid_paths(world, [near, far])
    [bounded_near, bounded_far] = grid_paths(world, [near, far], limit_m=10.0)
    assert full_near is not None and full_far is not None and bounded_far is None
    assert bounded_near is not None and np.array_equal(bounded_near, full_near)
    with pytest.raises(ValueError, match="reach must be at least 1"):
        make_planner("repair", reach=0.5)
    local = make_planner("repair", reach=1.5, reach_pad_m=1.0)  # 1.5 x 32 m + 1 m reaches (36, 6)
    assert [r.ok for r in local.plan(world, [far])] == [True]


def test_a_local_detour_goes_round_the_crate_and_keeps_the_rest_of_the_route() -> None:
    scenario = load_scenario(DATA / "crossing.toml")
    crate = scenario.hidden_obstacles[0]
    world = PlanningWorld(scenario.grid, robot_radius_m=0.25, extra_obstacles=[crate])
    rest = np.array([[14.0, 4.0], [30.0, 4.0], [30.0, 9.0], [36.0, 9.0]])  # through the crate, then on
    detours = LocalDetours(make_planner("repair", reach=3.0))
    jobs = [DetourJob("b", (14.0, 4.0), (14.0, 4.0), rest)]
    [(rid, path)] = detours.plan(world, jobs, CRATE_AREA).items()
    assert rid == "b" and world.path_valid(path)
    assert path[0].tolist() == [14.0, 4.0]
    # it rejoins the old route 2 m past the crate's area and keeps the rest of it as it was
    expected = [[21.75 + 2.0, 4.0], [30.0, 4.0], [30.0, 9.0], [36.0, 9.0]]
    assert np.allclose(path[-4:], expected), path
    length = float(np.sum(np.hypot(*np.diff(path, axis=0).T)))
    assert length < math.dist((14.0, 4.0), (30.0, 4.0)) + 5.0 + 6.0 + 8.0  # round the crate's north end
    # no detour within the disc (a tiny reach, round a crate 6 m long): left to the full repair
    tight = LocalDetours(make_planner("repair", reach=1.0, reach_pad_m=0.0), past_m=0.5)
    assert tight.plan(world, jobs, CRATE_AREA) == {}
