"""The exact Euclidean shortest path (planner `visibility`): A* over a visibility graph whose rows are
computed lazily and cached per world, the any-angle reference that continuous planners are compared
with (docs/design.md, "Grid geometry").

Radius 0 on a grid (the README's GEOMETRY CONVENTION, checked by `validate.GridValidator`): shortest
paths in the free cells bend only at convex corners of the blocked region, i.e. lattice points where
exactly one of the 4 cells is blocked (outside the map counts as blocked, so border points never
qualify; a pinch is never a bend: each of its free sides spans only 90°). Nodes are those corners plus
start and goal; the graph is exact.

Radius r > 0 or extra obstacles: nodes are the vertices of the world's convex obstacles inflated by
r·(1 + 1e-6) + 1e-9, edges checked by `world.segments_free` (exact clearance). The inflated polygons
contain the true r-neighbourhoods and exceed them by at most about 2 % of r near corners
(`ConvexPolygon.inflated`), so the result is valid and near-optimal, not exactly optimal.

Exact pruning. (1) Tangency, per edge: a node v is a bend of a shortest path only if the path wraps
around v's obstacle, so the obstacle's cone at v (between the edge directions e1, e2 at v; for a grid
corner the blocked cell's quadrant) lies on one side of the line through v and its neighbour u:
cross(u - v, e1) · cross(u - v, e2) >= 0. With u strictly inside the cone the segment enters the
obstacle; strictly inside the opposite cone the turn at v would exceed 180° on the obstacle's side, and
a turn that does not wrap the obstacle can be cut short through the free space beside v. Edges failing
at either end are never built. (2) Tautness, per expansion (`_taut`): the turn parent -> u -> w must
hold u's cone inside it. A shortest path's edge u -> w is taut for every optimal parent of u (otherwise
the cut would make w cheaper than the path through u), so A* stays exact. Both are checked against
brute force (all lattice points, no pruning) in tests/test_planning_reference.py.

Rows (the neighbours of a node, one vectorised segment test from it to all tangent candidates, short end
pieces first) are computed on first use and kept, with the rows of recent start/goal points, in a graph
cached per world object (a weak-keyed cache shared by planner instances, `visgraph.py`), so the ~1000
problems of a scenario file reuse them; a fused map version's graph starts from its base map's rows.
"""

from __future__ import annotations

import heapq
import math
import time
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from edge_server.planning.base import (
    PlanBudget,
    PlanFailure,
    PlanProblem,
    PlanResult,
    SequentialPlanner,
    finish,
    register,
)
from edge_server.planning.visgraph import TANGENT_TOL, VisibilityGraph, visibility_graph
from edge_server.planning.world import PlanningWorld

FloatArray = npt.NDArray[np.float64]
_DEADLINE_EVERY = 64  # expansions between budget checks

__all__ = ["VisibilityGraph", "VisibilityPlanner", "visibility_graph"]


@register("visibility")
class VisibilityPlanner(SequentialPlanner):
    """The exact any-angle optimum (radius 0 on a grid; near-exact with a radius, see the module
    docstring). A* with the Euclidean heuristic; `iterations` counts expanded nodes; `info` gives the
    graph size and the rows cached so far."""

    name: ClassVar[str] = "visibility"

    def plan_one(
        self, world: PlanningWorld, problem: PlanProblem, *, budget: PlanBudget, seed: int, t0: float
    ) -> PlanResult:
        g = visibility_graph(world)
        start, goal = np.asarray(problem.start, dtype=float), np.asarray(problem.goal, dtype=float)
        info = {"nodes": len(g.nodes), "rows_cached": len(g.rows)}
        if bool(world.segments_free(start[None], goal[None])[0]):
            return finish(world, np.stack([start, goal]), t0=t0, iterations=0, **info)
        n = len(g.nodes)
        to_goal = np.full(n, np.inf)
        gi, gd = g.from_point(goal)
        to_goal[gi] = gd
        h = np.hypot(*(g.nodes - goal).T)
        cost = np.full(n, np.inf)
        parent = np.full(n, -1, dtype=np.int64)  # -1: reached straight from the start
        closed = np.zeros(n, dtype=bool)
        si, sd = g.from_point(start)
        cost[si] = sd
        heap = [(c + hh, c, i) for c, hh, i in zip(sd.tolist(), h[si].tolist(), si.tolist(), strict=True)]
        heapq.heapify(heap)
        best, last = np.inf, -1  # the best complete path so far and its last node
        deadline = budget.deadline(t0)
        expanded = 0
        while heap:
            f, c, u = heapq.heappop(heap)
            if f >= best:  # the goal entry (or a path as good) comes first: done
                break
            if closed[u] or c > cost[u]:
                continue
            closed[u] = True
            expanded += 1
            if expanded % _DEADLINE_EVERY == 1:  # from the first expansion on
                failure = _over_budget(budget, deadline, expanded)
                if failure:
                    return PlanResult.failed(failure, time_s=time.perf_counter() - t0, iterations=expanded)
            # Tautness at u (`_taut`): the turn came_from -> u -> next must wrap u's cone (bisector q).
            a0, a1 = (start if parent[u] < 0 else g.nodes[parent[u]]) - g.nodes[u]
            q0, q1 = g.q[u]
            aq = a0 * q1 - a1 * q0
            if c + to_goal[u] < best:
                b0, b1 = goal - g.nodes[u]
                ab = a0 * b1 - a1 * b0
                if _taut(ab, aq, q0 * b1 - q1 * b0, math.hypot(a0, a1), math.hypot(b0, b1)):
                    best, last = c + to_goal[u], u
            nb, dist, bx, by, qb, longest = g.search_row(u)
            new = c + dist
            ab = a0 * by - a1 * bx
            keep = (new < cost[nb]) & _taut(ab, aq, qb, math.hypot(a0, a1), longest)
            nb, new = nb[keep], new[keep]
            cost[nb], parent[nb] = new, u
            for fv, cv, v in zip((new + h[nb]).tolist(), new.tolist(), nb.tolist(), strict=True):
                heapq.heappush(heap, (fv, cv, v))
        info["rows_cached"] = len(g.rows)
        if last < 0:
            return finish(world, None, t0=t0, iterations=expanded, **info)
        chain = [last]
        while parent[chain[-1]] >= 0:
            chain.append(int(parent[chain[-1]]))
        wp = np.concatenate([start[None], g.nodes[chain[::-1]], goal[None]])
        return finish(world, wp, t0=t0, iterations=expanded, **info)


def _taut(ab: Any, aq: float, qb: Any, la: float, lb: float) -> Any:
    """Whether the path p -> u -> w wraps around u's obstacle, from a = p - u, b = w - u and the cone's
    bisector q (|q| <= 2): ab = cross(a, b), aq = cross(a, q), qb = cross(q, b) (floats or (K,)
    arrays), la = |a|, lb >= |b|. The cone must lie inside the turn: q between a and b in the angle
    below 180°. A turn that does not wrap the obstacle can be cut short through the free space beside u,
    so no shortest path makes it, and pruning it keeps A* exact (an edge of a shortest path is taut for
    every optimal parent of u, or the cut would make its end cheaper). Straight passes (ab = 0) and
    rounding-level cases are kept: keeping too much is always safe."""
    return (ab * aq >= -TANGENT_TOL * 2 * la * la * lb) & (ab * qb >= -TANGENT_TOL * 2 * la * lb * lb)


def _over_budget(budget: PlanBudget, deadline: float | None, expanded: int) -> PlanFailure | None:
    if budget.cancelled():
        return PlanFailure.CANCELLED
    if deadline is not None and time.perf_counter() > deadline:
        return PlanFailure.TIMEOUT
    if budget.max_iterations is not None and expanded >= budget.max_iterations:
        return PlanFailure.TIMEOUT
    return None
