"""The corner lattice of a grid world: the graph `anyangle` searches.

Its vertices are the cell corners that are free points for the robot and touch a free cell of the
inflated grid (`PlanningWorld.search_blocked`); each is joined to the lattice points at the primitive
offsets (dx, dy) with max(|dx|, |dy|) <= `reach` whose segment is free by the exact test. Built once per
world (a world derived from a base world takes the base's lattice less what its extra obstacles take),
with the chunked exact segment test that tautening shares.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix

from edge_server.planning import validate
from edge_server.planning.world import PlanningWorld

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

DEFAULT_REACH = 3  # lattice offsets up to 3 cells: 32 directions, at most ~1 % longer than straight
_SEGMENTS_PER_CALL = 1 << 18  # segment tests per validator call: bounds its temporaries


def _offsets(reach: int) -> IntArray:
    """(D, 2) the primitive lattice offsets (dx, dy), one of each ± pair, with max(|dx|, |dy|) <= reach."""
    out = [
        (dx, dy)
        for dx in range(0, reach + 1)
        for dy in range(-reach, reach + 1)
        if (dx > 0 or dy > 0) and math.gcd(dx, abs(dy)) == 1
    ]
    return np.array(out, dtype=np.int64)


def segments_free(world: PlanningWorld, a: FloatArray, b: FloatArray) -> BoolArray:
    """(S,) the exact segment test between points the caller knows to be free, in chunks. A segment with
    a sample point strictly inside a blocked cell is refused first, without the exact test
    (`surely_blocked`): tautening asks about many long vertex pairs, most of them through a shelf."""
    out = np.zeros(len(a), dtype=bool)
    todo = np.flatnonzero(~surely_blocked(world, a, b))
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


def surely_blocked(world: PlanningWorld, a: FloatArray, b: FloatArray) -> BoolArray:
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
        seen = segments_free(world, points[u], points[v])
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
