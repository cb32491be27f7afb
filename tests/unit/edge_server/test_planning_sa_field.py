"""The annealer's field per map version: the base map's network once, the discovered obstacles beside it,
the same penalty as one network of everything."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from edge_server.planning.sa_config import SAConfig
from edge_server.planning.sa_field import FieldCache, FieldSum
from shared.geometry import Circle, ConvexPolygon
from shared.maps.grid import OccupancyGrid

ROOM = np.zeros((20, 30), dtype=np.int8)
ROOM[5:15, 10:12] = 100  # a wall across the middle
ROOM[0, :] = ROOM[-1, :] = 100


@pytest.mark.parametrize("radius", [0.0, 0.25])
@pytest.mark.parametrize("cutoff", [None, 2e-4])
def test_the_summed_field_is_the_field_of_everything(radius: float, cutoff: float | None) -> None:
    world = PlanningWorld(OccupancyGrid(ROOM, resolution_m=0.5), robot_radius_m=radius)
    version = world.with_obstacles(
        [Circle(3.0, 4.0, 0.4), ConvexPolygon.rectangle(8.0, 2.0, 9.0, 3.5), Circle(12.0, 7.5, 0.3)]
    )
    cfg = SAConfig(cutoff_z=cutoff)
    summed = FieldCache(cfg).field(version)
    assert isinstance(summed, FieldSum) and summed.count == len(version.convex_obstacles())
    one = FieldCache(cfg)
    whole = one._build(version, version.convex_obstacles(**one._inflation(version)), version.bounds)
    points = torch.rand(6000, 2, generator=torch.Generator().manual_seed(1)) * torch.tensor([15.0, 10.0])
    for t in (0.5, 0.05, 0.005):
        z0, g0, in0 = whole.evaluate(points, t, slack_m=0.01)
        z1, g1, in1 = summed.evaluate(points, t, slack_m=0.01)
        assert g0 is not None and g1 is not None
        assert torch.equal(in0, in1) and in0.any()
        # the two culls differ by the pairs at the edge of the reach, each worth at most the AND
        # neuron's floor σ(−0.5/T_o) = 4.5e-5 (or the cutoff): a few of those, no more
        assert torch.allclose(z0, z1, atol=2e-4)
        assert torch.allclose(g0, g1, rtol=1e-4, atol=1e-4 * float(g0.abs().max()))
        x, y = points.unbind(1)
        zx, gx, gy, inx = summed.evaluate_xy(x.contiguous(), y.contiguous(), t, slack_m=0.01)
        assert torch.allclose(zx, z1, atol=1e-6) and torch.equal(inx, in1)
        assert torch.allclose(torch.stack([gx, gy], 1), g1, rtol=1e-4, atol=1e-4 * float(g1.abs().max()))
    assert torch.equal(summed.inside_any(points), whole.inside_any(points))


def test_a_new_map_version_builds_only_its_discovered_obstacles() -> None:
    world = PlanningWorld(OccupancyGrid(ROOM, resolution_m=0.5), robot_radius_m=0.25)
    cache = FieldCache(SAConfig())
    v1 = cache.field(world.with_obstacles([Circle(3.0, 4.0, 0.4)]))
    v2 = cache.field(world.with_obstacles([Circle(3.0, 4.0, 0.4), Circle(12.0, 7.5, 0.3)]))
    assert isinstance(v1, FieldSum) and isinstance(v2, FieldSum)
    assert v1.base is v2.base and v1.extra is not v2.extra  # the map's own network once
    assert (v1.extra.count, v2.extra.count) == (1, 2)
    plain = cache.field(world)
    assert not isinstance(plain, FieldSum) and cache.field(world) is plain  # the same world: kept


def test_the_annealer_keeps_off_a_discovered_obstacle() -> None:
    world = PlanningWorld(OccupancyGrid(ROOM, resolution_m=0.5), robot_radius_m=0.2)
    version = world.with_obstacles([Circle(3.0, 7.5, 0.8)])  # on the straight line below the wall
    got = make_planner("sa").plan(version, [PlanProblem((1.0, 7.5), (4.5, 7.5))], seed=1)[0]
    assert got.ok and version.path_valid(got.waypoints)
    from edge_server.deadlock import distance_to_polyline

    assert float(distance_to_polyline(np.array([[3.0, 7.5]]), got.waypoints)[0]) >= 0.8 + 0.2 - 1e-6
