"""`anyangle`: shortest paths on the corner lattice of the grid, then tautened: a baseline, and the SA
planner's closest initial paths (a graph search on the inflated grid, not the exact `visibility` one).

The graph's vertices are the cell corners (lattice points, as in the original Theta* of Nash et al.,
AAAI 2007, and Lazy Theta*, AAAI 2010) that are free points for the robot and touch a free cell of the
inflated grid (`PlanningWorld.search_blocked`); each is joined to the lattice points at the primitive
offsets (dx, dy) with max(|dx|, |dy|) <= `reach` (32 directions for reach 3) whose segment is free by the
exact test (the radius-0 grid rule, or the clearance to the grid's rectangles and the extra obstacles for
a radius r > 0). The start and the goal join the free lattice points within `reach` of their cell that
they see, and each other when they see each other. Shortest paths come from `scipy.sparse.csgraph`'s
Dijkstra on the graph built once per world, many problems per graph, each call bounded by a guess of the
path length. A lattice path bends round the corners that an any-angle optimum touches (for radius 0 those
corners are lattice points); tautening then takes the shortest chain of its own turning points joined by
free segments (a DP over the visible pairs), which removes most of the lattice's directional error.

Not exact: the lattice path's homotopy class (which door, which aisle) is the lattice optimum's, which
can differ from the any-angle optimum's when the two are within the lattice's error (a few per mille on
the MovingAI maps); and for r > 0 the vertices are corners at least r from the obstacles, not the
tangent points of the inflated corners. Every path is free by construction (its segments passed the
exact test).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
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
    check_endpoints,
    finish,
    register,
)
from edge_server.planning.lattice import DEFAULT_REACH, CornerLattice, corner_lattice, segments_free
from edge_server.planning.lattice import segments_free as _segments_free
from edge_server.planning.lattice import surely_blocked as _surely_blocked
from edge_server.planning.tauten import tauten, tauten_many
from edge_server.planning.world import PlanningWorld

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_SOURCES_PER_CALL = 32  # problems sharing one graph with their endpoints added
_SOURCES_PER_DIJKSTRA = 4  # sources per csgraph call, of similar length: each call settles up to a bound

__all__ = [
    "DEFAULT_REACH",
    "AnyAngleLatticePlanner",
    "CornerLattice",
    "_segments_free",
    "_surely_blocked",
    "anyangle_paths",
    "corner_lattice",
    "tauten",
    "tauten_many",
]


def _candidates(world: PlanningWorld, lat: CornerLattice, xy: tuple[float, float]) -> IntArray:
    """The free lattice nodes within `reach` cells of the cell holding `xy` (its attachments, if seen)."""
    h, w = world.blocked.shape
    c, r = world.cell_of(xy)
    k0, k1 = max(0, c - lat.reach + 1), min(w, c + lat.reach)
    m0, m1 = max(0, r - lat.reach + 1), min(h, r + lat.reach)
    if k0 > k1 or m0 > m1:
        return np.zeros(0, dtype=np.int64)
    kk, mm = np.meshgrid(np.arange(k0, k1 + 1), np.arange(m0, m1 + 1))
    ks, ms = kk.ravel(), mm.ravel()
    return np.asarray((ms * (w + 1) + ks)[lat.free[ms, ks]], dtype=np.int64)


def _endpoint_edges(
    world: PlanningWorld, lat: CornerLattice, batch: Sequence[PlanProblem]
) -> tuple[IntArray, IntArray, FloatArray]:
    """(rows, cols, metres) of the edges joining the B problems' endpoints to the lattice: start i is node
    N + i with edges out only, goal i is node N + B + i with edges in only (so no path runs through
    another problem's endpoints), and start i -> goal i when they see each other."""
    n, b = lat.graph.shape[0], len(batch)
    rows, cols, far, near = [], [], [], []
    for i, prob in enumerate(batch):
        for xy, node, out in ((prob.start, n + i, True), (prob.goal, n + b + i, False)):
            cand = _candidates(world, lat, xy)
            ends = np.full(len(cand), node)
            rows.append(ends if out else cand)
            cols.append(cand if out else ends)
            far.append(lat.points[cand])
            near.append(np.broadcast_to(np.asarray(xy, dtype=float), (len(cand), 2)))
        rows.append(np.array([n + i]))
        cols.append(np.array([n + b + i]))
        far.append(np.asarray([prob.goal], dtype=float))
        near.append(np.asarray([prob.start], dtype=float))
    a, e = np.concatenate(near), np.concatenate(far)
    seen = segments_free(world, a, e)
    # a zero-length edge would be dropped by the sparse graph: keep it as a tiny one
    length = np.maximum(np.linalg.norm(e - a, axis=1), 1e-12)
    return np.concatenate(rows)[seen], np.concatenate(cols)[seen], length[seen]


def _solve(
    world: PlanningWorld, lat: CornerLattice, problems: Sequence[PlanProblem]
) -> list[FloatArray | None]:
    """One tautened lattice path (P, 2) per problem, or None. Problems are solved in batches of similar
    straight-line length, each with a Dijkstra bounded by a guess of its longest path length (so it does
    not settle the whole map), doubled for the problems it did not reach until the bound is lifted."""
    n = lat.graph.shape[0]
    coo = lat.graph.tocoo()
    raw: list[FloatArray | None] = [None] * len(problems)  # the lattice paths, tautened at the end
    straight = np.array([math.dist(p.start, p.goal) for p in problems])
    order = np.argsort(straight, kind="stable")
    slack = 2.0 * lat.reach * world.resolution_m
    for lo in range(0, len(problems), _SOURCES_PER_CALL):
        idx = order[lo : lo + _SOURCES_PER_CALL]
        batch = [problems[i] for i in idx]
        b = len(batch)
        rows, cols, wts = _endpoint_edges(world, lat, batch)
        graph = csr_matrix(
            (
                np.concatenate([coo.data, wts]),
                (np.concatenate([coo.row, rows]), np.concatenate([coo.col, cols])),
            ),
            (n + 2 * b,) * 2,
        )
        pts = np.concatenate([lat.points, [p.start for p in batch], [p.goal for p in batch]])
        for g0 in range(0, b, _SOURCES_PER_DIJKSTRA):  # short problems do not wait for long ones
            todo = np.arange(g0, min(b, g0 + _SOURCES_PER_DIJKSTRA))
            longest = float(straight[idx[todo]].max())
            limit = 1.5 * longest + slack
            while len(todo):
                dist, pred = dijkstra(graph, indices=n + todo, return_predecessors=True, limit=limit)
                reached = np.isfinite(dist[np.arange(len(todo)), n + b + todo])
                for row in np.flatnonzero(reached):
                    i = int(todo[row])
                    chain = [n + b + i]
                    while chain[-1] != n + i:
                        chain.append(int(pred[row, chain[-1]]))
                    raw[int(idx[i])] = pts[np.array(chain[::-1])]
                if not math.isfinite(limit):
                    break
                todo = todo[~reached]
                limit = 2.0 * limit if limit < 8.0 * longest + slack else math.inf
    found = [(i, p) for i, p in enumerate(raw) if p is not None]
    out: list[FloatArray | None] = [None] * len(problems)
    for (i, _), path in zip(found, tauten_many(world, [p for _, p in found]), strict=True):
        out[i] = path
    return out


def anyangle_paths(
    world: PlanningWorld, problems: Sequence[PlanProblem], *, reach: int = DEFAULT_REACH
) -> list[FloatArray | None]:
    """The tautened corner-lattice shortest path (P, 2) metres of each problem, start and goal included;
    None when no lattice path joins them."""
    return _solve(world, corner_lattice(world, reach), problems)


@register("anyangle")
class AnyAngleLatticePlanner:
    """`anyangle_paths` as a planner (not exact: a baseline and the SA planner's initial paths).
    `iterations` counts the path's waypoints; a problem's `time_s` is its share of its batch."""

    name: ClassVar[str] = "anyangle"

    def __init__(self, reach: int = DEFAULT_REACH) -> None:
        self.reach = reach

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
        for lo in range(0, len(problems), _SOURCES_PER_CALL):
            batch = problems[lo : lo + _SOURCES_PER_CALL]
            if budget.cancelled():
                results += [PlanResult.failed(PlanFailure.CANCELLED) for _ in batch]
                continue
            t0 = time.perf_counter()
            bad = [check_endpoints(world, p) for p in batch]
            todo = [p for p, f in zip(batch, bad, strict=True) if not f]
            paths = iter(anyangle_paths(world, todo, reach=self.reach))
            share = (time.perf_counter() - t0) / len(batch)
            for f in bad:
                if f:
                    results.append(PlanResult.failed(f, time_s=share))
                else:
                    wp = next(paths)
                    results.append(
                        finish(
                            world, wp, t0=time.perf_counter() - share, iterations=0 if wp is None else len(wp)
                        )
                    )
        return results
