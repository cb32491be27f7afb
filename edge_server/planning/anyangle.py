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
import weakref
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from edge_server.planning import validate
from edge_server.planning.base import (
    PlanBudget,
    PlanFailure,
    PlanProblem,
    PlanResult,
    check_endpoints,
    finish,
    register,
)
from edge_server.planning.world import PlanningWorld

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

DEFAULT_REACH = 3  # lattice offsets up to 3 cells: 32 directions, at most ~1 % longer than straight
_SOURCES_PER_CALL = 32  # problems sharing one graph with their endpoints added
_SOURCES_PER_DIJKSTRA = 4  # sources per csgraph call, of similar length: each call settles up to a bound
_SEGMENTS_PER_CALL = 1 << 18  # segment tests per validator call: bounds its temporaries

__all__ = [
    "AnyAngleLatticePlanner",
    "CornerLattice",
    "anyangle_paths",
    "corner_lattice",
    "tauten",
    "tauten_many",
]


def _offsets(reach: int) -> IntArray:
    """(D, 2) the primitive lattice offsets (dx, dy), one of each ± pair, with max(|dx|, |dy|) <= reach."""
    out = [
        (dx, dy)
        for dx in range(0, reach + 1)
        for dy in range(-reach, reach + 1)
        if (dx > 0 or dy > 0) and math.gcd(dx, abs(dy)) == 1
    ]
    return np.array(out, dtype=np.int64)


def _segments_free(world: PlanningWorld, a: FloatArray, b: FloatArray) -> BoolArray:
    """(S,) the exact segment test between points the caller knows to be free, in chunks. A segment with
    a sample point strictly inside a blocked cell is refused first, without the exact test
    (`_surely_blocked`): tautening asks about many long vertex pairs, most of them through a shelf."""
    out = np.zeros(len(a), dtype=bool)
    todo = np.flatnonzero(~_surely_blocked(world, a, b))
    a, b = a[todo], b[todo]
    exact_grid = world.robot_radius_m == 0 and not world.extra_obstacles
    for lo in range(0, len(a), _SEGMENTS_PER_CALL):
        sa, sb = a[lo : lo + _SEGMENTS_PER_CALL], b[lo : lo + _SEGMENTS_PER_CALL]
        idx = todo[lo : lo + len(sa)]
        if exact_grid:
            out[idx] = world.grid_validator.segments_free(sa, sb, endpoints_free=True)
        else:
            out[idx] = world.segments_free(sa, sb)
    return out


def _surely_blocked(world: PlanningWorld, a: FloatArray, b: FloatArray) -> BoolArray:
    """(S,) segments a-b with a sample point (every half cell along them) strictly inside a blocked cell:
    blocked for any robot radius, since the robot's centre would sit in an obstacle. False says nothing."""
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    u0 = (a - world.origin) / world.resolution_m  # cell units
    d = (b - a) / world.resolution_m
    n = np.maximum(np.ceil(2.0 * np.abs(d).max(axis=1)), 1).astype(np.int64) - 1  # interior samples
    h, w = world.blocked.shape
    out = np.zeros(len(a), dtype=bool)
    for lo in range(0, len(a), _SEGMENTS_PER_CALL):
        hi = min(len(a), lo + _SEGMENTS_PER_CALL)
        counts = n[lo:hi]
        seg = np.repeat(np.arange(lo, hi), counts)
        if len(seg) == 0:
            continue
        k = np.arange(len(seg)) - np.repeat(np.cumsum(counts) - counts, counts) + 1
        t = k / (n[seg] + 1.0)
        x = u0[seg, 0] + t * d[seg, 0]
        y = u0[seg, 1] + t * d[seg, 1]
        cx, cy = np.floor(x), np.floor(y)
        inside = (cx >= 0) & (cy >= 0) & (cx < w) & (cy < h) & (x > cx) & (y > cy)  # not on a grid line
        hit = np.zeros(len(seg), dtype=bool)
        hit[inside] = world.blocked[cy[inside].astype(np.int64), cx[inside].astype(np.int64)]
        out[np.unique(seg[hit])] = True
    return out


@dataclass(frozen=True)
class CornerLattice:
    """The free lattice points of a world and the free segments between them.

    Node m·(W+1) + k is lattice point (k, m), at origin + (k, m)·resolution metres. graph: (N, N) CSR of
    edge lengths in metres (symmetric); free: (H+1, W+1) the lattice points that are vertices;
    points: (N, 2) metres; reach: the longest offset, in cells.
    """

    graph: csr_matrix
    free: BoolArray
    points: FloatArray
    reach: int


def _build_lattice(world: PlanningWorld, reach: int) -> CornerLattice:
    h, w = world.blocked.shape
    ks, ms = np.meshgrid(np.arange(w + 1), np.arange(h + 1))
    points = np.stack([ks, ms], -1).reshape(-1, 2).astype(float) * world.resolution_m + world.origin
    free = world.points_free(points).reshape(h + 1, w + 1) & _next_to_search_cells(world)
    idx = np.arange((h + 1) * (w + 1)).reshape(h + 1, w + 1)
    src, dst, cost = [], [], []
    for dx, dy in _offsets(reach):
        # lattice point (k, m) -> (k + dx, m + dy), both inside and free
        m0, m1 = max(0, -dy), min(h + 1, h + 1 - dy)
        k1 = w + 1 - dx
        ok = free[m0:m1, 0:k1] & free[m0 + dy : m1 + dy, dx : dx + k1]
        mm, kk = np.nonzero(ok)
        mm += m0
        u, v = idx[mm, kk], idx[mm + dy, kk + dx]
        seen = _segments_free(world, points[u], points[v])
        src.append(u[seen])
        dst.append(v[seen])
        cost.append(np.full(int(seen.sum()), math.hypot(dx, dy) * world.resolution_m))
    s, d, c = np.concatenate(src), np.concatenate(dst), np.concatenate(cost)
    n = len(points)
    graph = csr_matrix((np.concatenate([c, c]), (np.concatenate([s, d]), np.concatenate([d, s]))), (n, n))
    return CornerLattice(graph, free, points, reach)


_LATTICES: weakref.WeakKeyDictionary[PlanningWorld, dict[int, CornerLattice]] = weakref.WeakKeyDictionary()


def corner_lattice(world: PlanningWorld, reach: int = DEFAULT_REACH) -> CornerLattice:
    """The world's `CornerLattice` for `reach`, built once per world object (cached while it lives). A
    world derived from a base world (`PlanningWorld.with_obstacles`) takes the base's lattice less what
    its extra obstacles take (`_derive_lattice`)."""
    per_world = _LATTICES.setdefault(world, {})
    lat = per_world.get(reach)
    if lat is None:
        if world.base is not None:
            lat = _derive_lattice(world, corner_lattice(world.base, reach))
        else:
            lat = _build_lattice(world, reach)
        per_world[reach] = lat
    return lat


def _next_to_search_cells(world: PlanningWorld) -> BoolArray:
    """(H+1, W+1) the lattice points that touch a free search cell: a lattice point counts only there (the
    inflated grid bounds the search)."""
    h, w = world.blocked.shape
    near = np.zeros((h + 1, w + 1), dtype=bool)
    cells = ~world.search_blocked
    for dm in (0, 1):
        for dk in (0, 1):
            near[dm : dm + h, dk : dk + w] |= cells
    return near


def _derive_lattice(world: PlanningWorld, base: CornerLattice) -> CornerLattice:
    """`_build_lattice(world)` from the lattice of `world.base`: the same vertices and edges. A vertex of
    the world is a base vertex clear of the extra obstacles and next to a free search cell of the world; an
    edge is a base edge between two such vertices whose segment is clear of the extra obstacles (its
    segment is free of the grid already)."""
    free = base.free & _next_to_search_cells(world)
    flat = free.reshape(-1)
    flat[flat] = validate.points_clear_of_obstacles(
        world.extra_obstacles, base.points[flat], world.robot_radius_m
    )
    coo = base.graph.tocoo()
    upper = coo.row < coo.col  # each edge once (the graph holds both directions)
    u, v, c = coo.row[upper], coo.col[upper], coo.data[upper]
    keep = flat[u] & flat[v]
    u, v, c = u[keep], v[keep], c[keep]
    clear = validate.segments_clear_of_obstacles(
        world.extra_obstacles, base.points[u], base.points[v], world.robot_radius_m
    )
    u, v, c = u[clear], v[clear], c[clear]
    n = len(base.points)
    graph = csr_matrix((np.concatenate([c, c]), (np.concatenate([u, v]), np.concatenate([v, u]))), (n, n))
    return CornerLattice(graph, free, base.points, base.reach)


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


def tauten(world: PlanningWorld, path: FloatArray) -> FloatArray:
    """The shortest chain (Q, 2) of the vertices of `path` (P, 2), first and last kept, whose consecutive
    points see each other (a DP over the visible pairs; the path's own segments are free)."""
    return tauten_many(world, [path])[0]


def tauten_many(world: PlanningWorld, paths: Sequence[FloatArray]) -> list[FloatArray]:
    """`tauten` of every path, with the visibility tests of all their vertex pairs in one exact check."""
    turning = [_turning_points(p) for p in paths]
    pairs = [np.triu_indices(len(p), 2) if len(p) > 2 else None for p in turning]
    starts = [p[ij[0]] for p, ij in zip(turning, pairs, strict=True) if ij is not None]
    ends = [p[ij[1]] for p, ij in zip(turning, pairs, strict=True) if ij is not None]
    seen_all: Iterator[BoolArray] = iter([])
    if starts:
        free = _segments_free(world, np.concatenate(starts), np.concatenate(ends))
        seen_all = iter(np.split(free, np.cumsum([len(a) for a in starts])[:-1]))
    out = []
    for path, ij in zip(turning, pairs, strict=True):
        if ij is None:
            out.append(path)
            continue
        p = len(path)
        seen = np.zeros((p, p), dtype=bool)
        seen[ij] = next(seen_all)
        seen[np.arange(p - 1), np.arange(1, p)] = True
        dist = np.linalg.norm(path[:, None] - path[None], axis=-1)
        best = np.full(p, np.inf)
        prev = np.zeros(p, dtype=np.int64)
        best[0] = 0.0
        for q in range(1, p):
            cand = np.where(seen[:q, q], best[:q] + dist[:q, q], np.inf)
            prev[q] = int(np.argmin(cand))
            best[q] = cand[prev[q]]
        chain = [p - 1]
        while chain[-1] != 0:
            chain.append(int(prev[chain[-1]]))
        out.append(path[chain[::-1]])
    return out


def _turning_points(path: FloatArray) -> FloatArray:
    """`path` without the inner vertices of its straight runs (they add nothing to tautening)."""
    if len(path) <= 2:
        return path
    step = np.diff(path, axis=0)
    cross = step[1:, 0] * step[:-1, 1] - step[1:, 1] * step[:-1, 0]
    turn = np.abs(cross) > 1e-9 * np.linalg.norm(step[1:], axis=1) * np.linalg.norm(step[:-1], axis=1)
    return np.concatenate([path[:1], path[1:-1][turn], path[-1:]])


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
    seen = _segments_free(world, a, e)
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
