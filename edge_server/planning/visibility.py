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
cached per world object (a weak-keyed cache shared by planner instances), so the ~1000 problems of a
scenario file reuse them.
"""

from __future__ import annotations

import functools
import heapq
import math
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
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
from edge_server.planning.world import PlanningWorld

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
SegmentTest = Callable[[FloatArray, FloatArray], BoolArray]
SearchRow = tuple[IntArray, FloatArray, FloatArray, FloatArray, FloatArray, float]

_STAGES_CELLS = (5.0, 15.0, 45.0)  # lengths of the end pieces tested first (cells)
_POINT_ROWS = 4096  # rows of start / goal points kept per graph (benchmarks rerun the same problems)
_KNOWN_MAX = 6000  # nodes up to which pair results are kept in an (N, N) int8 table (36 MB at most)
_TANGENT_TOL = 1e-9  # relative: collinear neighbours count as tangent
_DEADLINE_EVERY = 64  # expansions between budget checks

__all__ = ["VisibilityGraph", "VisibilityPlanner", "visibility_graph"]


@dataclass
class VisibilityGraph:
    """Nodes (N, 2) metres with their obstacle's edge directions e1, e2 (N, 2) (the obstacle's cone at
    the node lies between them), the exact segment test, the lengths (metres) of the end pieces tested
    first, and the rows computed so far: node -> (visible nodes (K,), distances (K,) metres)."""

    nodes: FloatArray
    e1: FloatArray
    e2: FloatArray
    segments_free: SegmentTest
    stage_m: tuple[float, ...]
    rows: dict[int, tuple[IntArray, FloatArray]] = field(default_factory=dict)
    point_rows: dict[tuple[float, float], tuple[IntArray, FloatArray]] = field(default_factory=dict)
    q: FloatArray = field(init=False)  # (N, 2) the bisector of each node's obstacle cone (e1, e2)
    known: npt.NDArray[np.int8] | None = field(init=False)  # (N, N) pair results, for N <= _KNOWN_MAX
    _search_rows: dict[int, SearchRow] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.nodes)
        self.known = np.zeros((n, n), dtype=np.int8) if n <= _KNOWN_MAX else None
        l1 = np.maximum(np.hypot(self.e1[:, :1], self.e1[:, 1:]), 1e-300)
        l2 = np.maximum(np.hypot(self.e2[:, :1], self.e2[:, 1:]), 1e-300)
        self.q = self.e1 / l1 + self.e2 / l2

    def tangent(self, src: FloatArray, idx: IntArray) -> BoolArray:
        """(K,) whether the line from `src` (2,) to nodes `idx` (K,) is tangent at those nodes."""
        rel = src - self.nodes[idx]
        c1 = rel[:, 0] * self.e1[idx, 1] - rel[:, 1] * self.e1[idx, 0]
        c2 = rel[:, 0] * self.e2[idx, 1] - rel[:, 1] * self.e2[idx, 0]
        scale = np.einsum("ij,ij->i", rel, rel) * np.hypot(*self.e1[idx].T) * np.hypot(*self.e2[idx].T)
        return np.asarray(c1 * c2 >= -_TANGENT_TOL * scale, dtype=np.bool_)

    def _visible(self, src: FloatArray, idx: IntArray) -> tuple[IntArray, FloatArray]:
        """The nodes among `idx` that `src` sees, with their distances. Each stage first tests a piece of
        growing length at both ends of the longer segments (a piece that fails proves the whole segment
        fails; most blocked rays fail near one of their ends), then the survivors are tested whole."""
        d = self.nodes[idx] - src
        length = np.hypot(d[:, 0], d[:, 1])
        keep = length > 0
        idx, d, length = idx[keep], d[keep], length[keep]
        alive = np.arange(len(idx))
        for stage in self.stage_m:
            longer = alive[length[alive] > 2 * stage]
            if not len(longer):
                break
            piece = d[longer] * (stage / length[longer])[:, None]
            near, far = src + piece, src + d[longer]
            ok = self.segments_free(
                np.concatenate([np.broadcast_to(src, near.shape), far - piece]), np.concatenate([near, far])
            )
            passed = ok[: len(longer)] & ok[len(longer) :]
            alive = np.union1d(alive[length[alive] <= 2 * stage], longer[passed])
        ok = self.segments_free(np.broadcast_to(src, (len(alive), 2)), src + d[alive])
        alive = alive[ok]
        return idx[alive], length[alive]

    def from_point(self, xy: FloatArray) -> tuple[IntArray, FloatArray]:
        """Nodes visible from a free point `xy` (2,) metres along lines tangent at the nodes (the last
        `_POINT_ROWS` points are remembered)."""
        key = (float(xy[0]), float(xy[1]))
        r = self.point_rows.pop(key, None)
        if r is None:
            idx = np.arange(len(self.nodes))
            r = self._visible(xy, idx[self.tangent(xy, idx)])
            if len(self.point_rows) >= _POINT_ROWS:
                self.point_rows.pop(next(iter(self.point_rows)))
        self.point_rows[key] = r  # most recent last
        return r

    def search_row(self, i: int) -> SearchRow:
        """Node i's row with what the taut test needs: neighbours (K,), distances (K,), offsets
        bx, by (K,) from node i, cross(q_i, offset) (K,) and the longest distance."""
        r = self._search_rows.get(i)
        if r is None:
            idx, dist = self.row(i)
            b = self.nodes[idx] - self.nodes[i]
            qb = self.q[i, 0] * b[:, 1] - self.q[i, 1] * b[:, 0]
            r = self._search_rows[i] = (
                idx,
                dist,
                b[:, 0].copy(),
                b[:, 1].copy(),
                qb,
                float(dist.max(initial=0)),
            )
        return r

    def row(self, i: int) -> tuple[IntArray, FloatArray]:
        """Node i's neighbours (tangent at both ends, visible) and distances; computed once, cached.
        Visibility is symmetric: pairs already tested from the other end are not tested again."""
        r = self.rows.get(i)
        if r is None:
            src = self.nodes[i]
            idx = np.flatnonzero(np.arange(len(self.nodes)) != i)
            idx = idx[self.tangent(src, idx)]
            rel = self.nodes[idx] - src  # tangency at i itself: the same test with the roles swapped
            c1 = rel[:, 0] * self.e1[i, 1] - rel[:, 1] * self.e1[i, 0]
            c2 = rel[:, 0] * self.e2[i, 1] - rel[:, 1] * self.e2[i, 0]
            scale = np.einsum("ij,ij->i", rel, rel) * np.hypot(*self.e1[i]) * np.hypot(*self.e2[i])
            idx = idx[c1 * c2 >= -_TANGENT_TOL * scale]
            if self.known is None:
                r = self._visible(src, idx)
            else:
                state = self.known[i, idx]  # 1 seen from the other end, -1 blocked, 0 not tested yet
                new_idx, _ = self._visible(src, idx[state == 0])
                self.known[idx[state == 0], i] = -1
                self.known[new_idx, i] = 1
                seen = np.union1d(idx[state == 1], new_idx)
                r = (seen, np.hypot(*(self.nodes[seen] - src).T))
            self.rows[i] = r
        return r


def _grid_graph(world: PlanningWorld) -> VisibilityGraph:
    """Radius 0: the convex corners of the blocked cells (exactly one of 4 cells blocked)."""
    bp = np.pad(world.blocked, 1, constant_values=True)
    q00, q10, q01, q11 = bp[:-1, :-1], bp[:-1, 1:], bp[1:, :-1], bp[1:, 1:]  # around lattice (k, m)
    one = (q00.astype(np.int8) + q10 + q01 + q11) == 1
    m, k = np.nonzero(one)
    sx = np.where(q10[m, k] | q11[m, k], 1.0, -1.0)  # the blocked cell lies towards +x or -x
    sy = np.where(q01[m, k] | q11[m, k], 1.0, -1.0)
    nodes = world.origin + np.stack([k, m], axis=1) * world.resolution_m
    zeros = np.zeros_like(sx)
    v = world.grid_validator
    test = functools.partial(v.segments_free, endpoints_free=True)  # corners and checked endpoints
    stages = tuple(s * world.resolution_m for s in _STAGES_CELLS)
    return VisibilityGraph(nodes, np.stack([sx, zeros], 1), np.stack([zeros, sy], 1), test, stages)


def _polygon_graph(world: PlanningWorld) -> VisibilityGraph:
    """Radius > 0 or extra obstacles: the free vertices of the inflated convex obstacles."""
    polys = world.convex_obstacles(inflate_m=world.robot_radius_m * (1 + 1e-6) + 1e-9)
    verts = [p.vertices for p in polys]
    if verts:
        v = np.concatenate(verts)
        prev = np.concatenate([np.roll(p, 1, axis=0) for p in verts]) - v
        nxt = np.concatenate([np.roll(p, -1, axis=0) for p in verts]) - v
    else:
        v = prev = nxt = np.zeros((0, 2))
    free = world.points_free(v) if len(v) else np.zeros(0, dtype=bool)
    stages = tuple(s * world.resolution_m for s in _STAGES_CELLS)
    return VisibilityGraph(v[free], prev[free], nxt[free], world.segments_free, stages)


_GRAPHS: weakref.WeakKeyDictionary[PlanningWorld, VisibilityGraph] = weakref.WeakKeyDictionary()


def visibility_graph(world: PlanningWorld) -> VisibilityGraph:
    """The world's visibility graph (rows filled lazily), one per world object while it lives."""
    g = _GRAPHS.get(world)
    if g is None:
        exact_grid = world.robot_radius_m == 0 and not world.extra_obstacles
        g = _GRAPHS[world] = _grid_graph(world) if exact_grid else _polygon_graph(world)
    return g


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
    return (ab * aq >= -_TANGENT_TOL * 2 * la * la * lb) & (ab * qb >= -_TANGENT_TOL * 2 * la * lb * lb)


def _over_budget(budget: PlanBudget, deadline: float | None, expanded: int) -> PlanFailure | None:
    if budget.cancelled():
        return PlanFailure.CANCELLED
    if deadline is not None and time.perf_counter() > deadline:
        return PlanFailure.TIMEOUT
    if budget.max_iterations is not None and expanded >= budget.max_iterations:
        return PlanFailure.TIMEOUT
    return None
