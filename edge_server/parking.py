"""How far a robot would drive to each parking spot (edge_server.tasks sends a waiting robot to the
nearest free one): the shortest path on the map's 8-connected grid, inflated by the default robot radius
(edge_server.planning.gridsearch), from every spot, solved once when the edge starts (one multi-source
Dijkstra, `scipy.sparse.csgraph`) and kept as float32 (spots × cells: 68 spots on the narrow hall's
120 × 80 cells take 2.6 MB). A position off the search grid (inside an inflated obstacle) or a spot
unreachable from it falls back to the straight-line distance, plus the map's diagonal for unreachable.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.sparse.csgraph import dijkstra

from edge_server.planning.gridsearch import grid_graph
from edge_server.planning.world import PlanningWorld
from shared.maps import OccupancyGrid, Station
from shared.maps.scenario import DEFAULT_ROBOT_RADIUS_M


class SpotDistances:
    """`distance(spot, xy)`: metres from `xy` to the parking spot along the grid (module docstring)."""

    def __init__(
        self, grid: OccupancyGrid, spots: Sequence[Station], *, radius_m: float = DEFAULT_ROBOT_RADIUS_M
    ) -> None:
        self._world = PlanningWorld(grid, robot_radius_m=radius_m)
        self._graph = grid_graph(self._world)
        nodes = {s.name: self._graph.node_of(self._world, s.position) for s in spots}
        self._row = {name: k for k, name in enumerate(n for n, node in nodes.items() if node is not None)}
        sources = [node for node in nodes.values() if node is not None]
        n_cells = self._graph.free.size
        self._dist = (
            dijkstra(self._graph.graph, indices=sources).astype(np.float32)
            if sources
            else np.zeros((0, n_cells), dtype=np.float32)
        )
        w, h = grid.size_m
        self._far = math.hypot(w, h)

    def __call__(self, spot: Station, xy: tuple[float, float]) -> float:
        straight = math.dist(spot.position, xy)
        k = self._row.get(spot.name)
        node = self._graph.node_of(self._world, xy)
        if k is None or node is None:
            return straight
        d = float(self._dist[k, node])
        return d if math.isfinite(d) else straight + self._far


__all__ = ["SpotDistances"]
