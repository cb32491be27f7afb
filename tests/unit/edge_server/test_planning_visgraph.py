"""A map version's visibility graph, derived from its base map's: the same nodes, rows and paths as one
built from scratch on the version."""

from __future__ import annotations

import numpy as np
import pytest

from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from edge_server.planning.visgraph import VersionGraph, _polygon_graph, visibility_graph
from shared.geometry import Circle, ConvexPolygon
from shared.maps.grid import OccupancyGrid

HALL = np.zeros((24, 36), dtype=np.int8)
for x0 in (6, 14, 22, 30):  # four racks with aisles between them
    HALL[4:20, x0 : x0 + 2] = 100
HALL[11:13, :4] = 100
EXTRAS = [
    Circle(9.0, 6.0, 0.5),  # a pallet in an aisle
    ConvexPolygon.rectangle(17.0, 14.0, 18.5, 16.0),
    Circle(8.3, 20.6, 0.3),  # beside a rack's corner: a base node lies within the radius of it
]


def _key(points: np.ndarray) -> set[tuple[float, float]]:
    return {(round(float(x), 9), round(float(y), 9)) for x, y in points}


def _rows(g: object) -> dict[tuple[float, float], set[tuple[float, float]]]:
    assert hasattr(g, "nodes") and hasattr(g, "row")
    return {
        (round(float(g.nodes[i][0]), 9), round(float(g.nodes[i][1]), 9)): _key(g.nodes[g.row(i)[0]])
        for i in range(len(g.nodes))
    }


@pytest.fixture(scope="module")
def base() -> PlanningWorld:
    return PlanningWorld(OccupancyGrid(HALL, resolution_m=1.0), robot_radius_m=0.25)


def test_a_version_graph_has_the_nodes_and_rows_of_one_built_on_the_version(base: PlanningWorld) -> None:
    visibility_graph(base).row(0)  # some base rows computed before the version exists
    version = base.with_obstacles(EXTRAS)
    derived = visibility_graph(version)
    assert isinstance(derived, VersionGraph) and derived.base is visibility_graph(base)
    assert derived.n_base < len(visibility_graph(base).nodes)  # a base node lies in the third extra
    scratch = _polygon_graph(version)
    assert _key(derived.nodes) == _key(scratch.nodes)
    assert _rows(derived) == _rows(scratch)
    for xy in [(1.0, 1.0), (12.0, 10.0), (33.0, 22.0), (9.0, 4.5)]:  # the last beside the pallet
        point = np.array(xy)
        assert _key(derived.nodes[derived.from_point(point)[0]]) == _key(
            scratch.nodes[scratch.from_point(point)[0]]
        )


def test_paths_on_a_version_are_those_of_a_graph_built_from_scratch(base: PlanningWorld) -> None:
    rng = np.random.default_rng(4)
    version = base.with_obstacles(EXTRAS)
    free = np.argwhere(~version.search_blocked)
    picks = free[rng.choice(len(free), size=(12, 2))]
    problems = [
        PlanProblem(version.cell_centre(a[1], a[0]), version.cell_centre(b[1], b[0])) for a, b in picks
    ]
    got = make_planner("visibility").plan(version, problems)
    twin = PlanningWorld(version.grid, robot_radius_m=0.25, extra_obstacles=EXTRAS)  # no base: from scratch
    assert not isinstance(visibility_graph(twin), VersionGraph)
    want = make_planner("visibility").plan(twin, problems)
    assert sum(r.ok for r in got) >= 10
    for g, w in zip(got, want, strict=True):
        assert g.ok == w.ok
        if g.ok:
            assert g.length_m == pytest.approx(w.length_m, abs=1e-9)
            assert version.path_valid(g.waypoints)
