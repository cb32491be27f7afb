"""Grid-search baselines on the inflated grid (`PlanningWorld.search_blocked`): `astar`, the 8-connected
grid optimum, and `thetastar`, any-angle Theta* (Nash, Daniel, Koenig, Felner, AAAI 2007; Nav2 ships a
Theta* planner). `grid_path` / `grid_paths` give the A* cell-centre path for other planners (the SA
planner starts from it).

8-connected moves follow the MovingAI rule (docs/design.md, "Grid geometry"): a cardinal step costs 1 cell, a
diagonal step sqrt(2) cells and is allowed only when both orthogonal neighbours are free, so on the
benchmark maps (radius 0) A* lengths equal a scenario's `optimal_length` (tested). Paths run between
the cells holding the start and the goal; waypoints are the start, the cell centres where the path
turns, the goal. The search cells are those of `search_blocked` left free whose centres are also exact
free points, so every grid step is valid (for r > 0 the nearest point of a blocked cell to any point of
a cardinal or a corner-safe diagonal step between such centres is nearest to one of its end centres).

`astar` is solved as exact Dijkstra with `scipy.sparse.csgraph` on a graph cached per world (several
sources per call): the same optimal lengths as A*, and in C instead of a Python heap.
"""

from __future__ import annotations

import functools
import heapq
import math
import time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from edge_server.planning.base import (
    PlanBudget,
    PlanFailure,
    PlanProblem,
    PlanResult,
    SequentialPlanner,
    check_endpoints,
    finish,
    register,
)
from edge_server.planning.validate import (
    segments_clear_of_obstacles,
    segments_clear_of_rects,
)
from edge_server.planning.world import PlanningWorld

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
SegmentTest = Callable[[FloatArray, FloatArray], BoolArray]

_SOURCES_PER_CALL = 32  # Dijkstra sources solved together: bounds the (k, H·W) distance arrays
_DEADLINE_EVERY = 256  # expansions between time-budget checks

__all__ = ["AStarPlanner", "GridGraph", "ThetaStarPlanner", "grid_graph", "grid_path", "grid_paths"]


@dataclass(frozen=True)
class GridGraph:
    """The 8-connected graph over a world's free search cells: node r·W + c is cell (c, r).

    graph: (H·W, H·W) CSR, edge weights in metres; `free`: (H, W) the search cells a path may use
    (free in `search_blocked` and with a free centre); centres: (H·W, 2) cell centres in metres.
    """

    graph: csr_matrix
    free: npt.NDArray[np.bool_]
    centres: FloatArray

    def node_of(self, world: PlanningWorld, xy: tuple[float, float]) -> int | None:
        """The node of the cell holding `xy`, or None when it is off the grid or not a free search cell."""
        c, r = world.cell_of(xy)
        h, w = self.free.shape
        if not (0 <= c < w and 0 <= r < h and self.free[r, c]):
            return None
        return int(r * w + c)


def _build_graph(world: PlanningWorld) -> GridGraph:
    h, w = world.search_blocked.shape
    if world.base is not None:
        # the base world's free cells, less those the extra obstacles take: the same as the exact test
        # below (a centre free in the base world is free here when it is clear of the extras)
        base = grid_graph(world.base)
        free = base.free & ~world.search_blocked
        centres = base.centres
    else:
        centres = world.cell_centres().reshape(-1, 2)
        free = ~world.search_blocked  # and centres that are exactly free points (the search grid is a guess)
        free[free] = world.points_free(centres[free.ravel()])
    fp = np.pad(free, 1)  # outside is not free
    idx = np.arange(h * w).reshape(h, w)
    src, dst, cost = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ok = free & fp[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
        if dr and dc:  # MovingAI rule: no corner cutting, no squeezing between diagonal blocked cells
            ok &= fp[1 + dr : 1 + dr + h, 1 : 1 + w] & fp[1 : 1 + h, 1 + dc : 1 + dc + w]
        r, c = np.nonzero(ok)
        src.append(idx[r, c])
        dst.append(idx[r + dr, c + dc])
        cost.append(np.full(len(r), math.hypot(dr, dc) * world.resolution_m))
    s, d, wt = np.concatenate(src), np.concatenate(dst), np.concatenate(cost)
    graph = csr_matrix(
        (np.concatenate([wt, wt]), (np.concatenate([s, d]), np.concatenate([d, s]))), (h * w,) * 2
    )
    return GridGraph(graph, free, centres)


_GRAPHS: weakref.WeakKeyDictionary[PlanningWorld, GridGraph] = weakref.WeakKeyDictionary()


def grid_graph(world: PlanningWorld) -> GridGraph:
    """The world's `GridGraph`, built once per world object (cached while the world lives)."""
    g = _GRAPHS.get(world)
    if g is None:
        g = _GRAPHS[world] = _build_graph(world)
    return g


def _polyline(start_xy: tuple[float, float], centres: FloatArray, goal_xy: tuple[float, float]) -> FloatArray:
    """(P, 2) start, the centres (K, 2) where the direction changes, goal; repeated points dropped."""
    if len(centres) > 2:
        step = np.diff(centres, axis=0)
        turn = np.abs(step[1:, 0] * step[:-1, 1] - step[1:, 1] * step[:-1, 0]) > 1e-12 * np.abs(step).max()
        centres = np.concatenate([centres[:1], centres[1:-1][turn], centres[-1:]])
    w = np.concatenate([np.asarray([start_xy], dtype=float), centres, np.asarray([goal_xy], dtype=float)])
    keep = np.concatenate([[True], np.any(np.abs(np.diff(w, axis=0)) > 1e-12, axis=1)])
    out = w[keep]
    return out if len(out) >= 2 else np.stack([w[0], w[-1]])


def _walk(pred: IntArray, src: int, dst: int) -> IntArray | None:
    """Nodes from src to dst along Dijkstra predecessors, or None when dst is unreachable."""
    if src == dst:
        return np.array([src], dtype=np.int64)
    if pred[dst] < 0:
        return None
    nodes = [dst]
    while nodes[-1] != src:
        nodes.append(int(pred[nodes[-1]]))
    return np.array(nodes[::-1], dtype=np.int64)


def _cell_paths(
    world: PlanningWorld, problems: Sequence[PlanProblem], limit_m: float = math.inf
) -> list[IntArray | None]:
    """The exact 8-connected node path of each problem (None: an endpoint cell is not a free search cell,
    or the cells are not connected). Problems sharing a start cell share one Dijkstra run; distinct
    starts are solved `_SOURCES_PER_CALL` at a time by one multi-source csgraph.dijkstra call."""
    g = grid_graph(world)
    ends = [(g.node_of(world, p.start), g.node_of(world, p.goal)) for p in problems]
    out: list[IntArray | None] = [None] * len(problems)
    sources = sorted({s for s, t in ends if s is not None and t is not None})
    for k in range(0, len(sources), _SOURCES_PER_CALL):
        chunk = sources[k : k + _SOURCES_PER_CALL]
        _, pred = dijkstra(g.graph, indices=chunk, return_predecessors=True, limit=limit_m)
        row = {s: i for i, s in enumerate(chunk)}
        for i, (s, t) in enumerate(ends):
            if s is not None and t is not None and s in row:
                out[i] = _walk(pred[row[s]], s, t)
    return out


def grid_paths(
    world: PlanningWorld, problems: Sequence[PlanProblem], *, limit_m: float = math.inf
) -> list[FloatArray | None]:
    """The A* (8-connected, exact) path of each problem as (P, 2) metres: start, turning cell centres,
    goal; None when an endpoint's cell is not a free search cell or the cells are not connected, or
    (with `limit_m`) when the goal's cell is farther than that along the grid: the search stops there,
    so a bounded search costs what its disc holds, not the whole map."""
    centres = grid_graph(world).centres
    return [
        None if nodes is None else _polyline(p.start, centres[nodes], p.goal)
        for p, nodes in zip(problems, _cell_paths(world, problems, limit_m), strict=True)
    ]


def grid_path(
    world: PlanningWorld, start_xy: tuple[float, float], goal_xy: tuple[float, float]
) -> FloatArray | None:
    """The A* path (P, 2) metres from `start_xy` to `goal_xy` (see `grid_paths`), or None."""
    return grid_paths(world, [PlanProblem(start_xy, goal_xy)])[0]


@register("astar")
class AStarPlanner:
    """The 8-connected grid optimum: exact Dijkstra over the cached grid graph (it returns A*'s
    lengths; multi-source runs amortise better than per-problem A* in Python). `iterations` counts the
    path's cells; a problem's `time_s` is its share of its batch."""

    name: ClassVar[str] = "astar"

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        budget = budget or PlanBudget()
        results: list[PlanResult] = []
        centres = grid_graph(world).centres
        for k in range(0, len(problems), _SOURCES_PER_CALL):
            batch = problems[k : k + _SOURCES_PER_CALL]
            if budget.cancelled():
                results += [PlanResult.failed(PlanFailure.CANCELLED) for _ in batch]
                continue
            t0 = time.perf_counter()
            paths = _cell_paths(world, batch)
            share = (time.perf_counter() - t0) / len(batch)
            for problem, nodes in zip(batch, paths, strict=True):
                t1 = time.perf_counter() - share
                bad = check_endpoints(world, problem)
                if bad:
                    results.append(PlanResult.failed(bad, time_s=time.perf_counter() - t1))
                    continue
                wp = None if nodes is None else _polyline(problem.start, centres[nodes], problem.goal)
                results.append(finish(world, wp, t0=t1, iterations=0 if nodes is None else len(nodes)))
        return results


def _over_budget(budget: PlanBudget, deadline: float | None, expanded: int) -> PlanFailure | None:
    """CANCELLED, TIMEOUT (wall time or `max_iterations` expansions), or None to go on."""
    if budget.cancelled():
        return PlanFailure.CANCELLED
    if deadline is not None and time.perf_counter() > deadline:
        return PlanFailure.TIMEOUT
    if budget.max_iterations is not None and expanded >= budget.max_iterations:
        return PlanFailure.TIMEOUT
    return None


def _centre_segment_test(world: PlanningWorld) -> SegmentTest:
    """The exact segment test between centres of free search cells, which are free points (so their own
    test is skipped): the radius-0 grid rule, or the clearance to the rectangles and extra obstacles."""
    radius = world.robot_radius_m
    if radius == 0 and not world.extra_obstacles:
        v = world.grid_validator
        return functools.partial(v.segments_free, endpoints_free=True)
    if radius == 0:
        return world.segments_free
    rects, extra = world.rects_m, world.extra_obstacles

    def test(a: FloatArray, b: FloatArray) -> BoolArray:
        ok = segments_clear_of_rects(rects, a, b, radius)
        if extra and ok.any():
            ok[ok] = segments_clear_of_obstacles(extra, a[ok], b[ok], radius)
        return ok

    return test


@register("thetastar")
class ThetaStarPlanner(SequentialPlanner):
    """Any-angle Theta* over cell centres: a node reached from s takes s's parent as its own parent
    whenever the segment between them is free (line of sight), else s. Not optimal (a baseline).
    Line of sight: the radius-0 grid rule on the map, or `world.segments_free` for a radius > 0 or extra
    obstacles. `iterations` counts expanded cells."""

    name: ClassVar[str] = "thetastar"

    def __init__(self) -> None:
        self._tests: weakref.WeakKeyDictionary[PlanningWorld, SegmentTest] = weakref.WeakKeyDictionary()

    def _line_of_sight(self, world: PlanningWorld) -> SegmentTest:
        los = self._tests.get(world)
        if los is None:
            los = self._tests[world] = _centre_segment_test(world)
        return los

    def plan_one(
        self, world: PlanningWorld, problem: PlanProblem, *, budget: PlanBudget, seed: int, t0: float
    ) -> PlanResult:
        g = grid_graph(world)
        s, t = g.node_of(world, problem.start), g.node_of(world, problem.goal)
        if s is None or t is None:
            return finish(world, None, t0=t0, iterations=0, reason="endpoint cell blocked in the search grid")
        los = self._line_of_sight(world)
        xy, indptr, indices, data = g.centres, g.graph.indptr, g.graph.indices, g.graph.data
        n = len(xy)
        cost = np.full(n, np.inf)
        parent = np.full(n, -1, dtype=np.int64)
        closed = np.zeros(n, dtype=bool)
        goal = xy[t]
        cost[s], parent[s] = 0.0, s
        heap = [(float(np.hypot(*(xy[s] - goal))), s)]
        deadline = budget.deadline(t0)
        expanded = 0
        while heap:
            _, u = heapq.heappop(heap)
            if closed[u]:
                continue
            if u == t:
                break
            closed[u] = True
            expanded += 1
            if expanded % _DEADLINE_EVERY == 1:  # from the first expansion on
                stop = _over_budget(budget, deadline, expanded)
                if stop:
                    return PlanResult.failed(stop, time_s=time.perf_counter() - t0, iterations=expanded)
            nb = indices[indptr[u] : indptr[u + 1]]
            step = data[indptr[u] : indptr[u + 1]]
            open_ = ~closed[nb]
            nb, step = nb[open_], step[open_]
            if not len(nb):
                continue
            p = int(parent[u])
            new_cost, new_parent = cost[u] + step, np.full(len(nb), u)
            if p != u:  # path 2: straight from u's parent when it sees the neighbour
                via_p = cost[p] + np.hypot(*(xy[nb] - xy[p]).T)
                # Only where path 2 would improve n: elsewhere neither path does (path 1 >= path 2).
                ask = np.flatnonzero(via_p < cost[nb])
                if len(ask):
                    seen = np.zeros(len(nb), dtype=bool)
                    seen[ask] = los(np.broadcast_to(xy[p], (len(ask), 2)), xy[nb[ask]])
                    new_cost = np.where(seen, via_p, new_cost)
                    new_parent = np.where(seen, p, new_parent)
            better = new_cost < cost[nb]
            vb = nb[better]
            cost[vb], parent[vb] = new_cost[better], new_parent[better]
            f = cost[vb] + np.hypot(*(xy[vb] - goal).T)
            for fv, v in zip(f.tolist(), vb.tolist(), strict=True):
                heapq.heappush(heap, (fv, v))
        if not np.isfinite(cost[t]):
            return finish(world, None, t0=t0, iterations=expanded)
        chain = [t]
        while chain[-1] != s:
            chain.append(int(parent[chain[-1]]))
        wp = _polyline(problem.start, xy[np.array(chain[::-1])], problem.goal)
        return finish(world, wp, t0=t0, iterations=expanded)
