"""The visibility graph of the `visibility` planner (edge_server/planning/visibility.py): nodes, the
exact segment test, and each node's row of visible neighbours, computed lazily and cached per world.

A fused map version is a new world on its base map (`PlanningWorld.with_obstacles`): its graph
(`VersionGraph`) is derived from the base map's, so the rows the fleet's earlier plans computed carry
over. A base node inside a discovered obstacle is dropped; a base row loses the edges a discovered
obstacle blocks (the segment test against those obstacles only) and gains the tangent, visible edges to
the discovered obstacles' own vertices; their rows are computed in full. The node set and every row are
the ones a graph built from scratch on the version has (checked in tests), so paths are the same.
"""

from __future__ import annotations

import functools
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from edge_server.planning import validate
from edge_server.planning.world import PlanningWorld
from shared.geometry import DEFAULT_CORNER_STEP_RAD, ConvexPolygon, Obstacle

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
SegmentTest = Callable[[FloatArray, FloatArray], BoolArray]
SearchRow = tuple[IntArray, FloatArray, FloatArray, FloatArray, FloatArray, float]

_STAGES_CELLS = (5.0, 15.0, 45.0)  # lengths of the end pieces tested first (cells)
_POINT_ROWS = 4096  # rows of start / goal points kept per graph (benchmarks rerun the same problems)
_KNOWN_MAX = 6000  # nodes up to which pair results are kept in an (N, N) int8 table (36 MB at most)
TANGENT_TOL = 1e-9  # relative: collinear neighbours count as tangent

__all__ = ["VersionGraph", "VisibilityGraph", "visibility_graph"]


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
        return np.asarray(c1 * c2 >= -TANGENT_TOL * scale, dtype=np.bool_)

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
            idx = idx[c1 * c2 >= -TANGENT_TOL * scale]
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
    """The world's visibility graph (rows filled lazily), one per world object while it lives; a map
    version's (a world with a base map of the same radius > 0 and discovered obstacles) derived from
    its base map's (`VersionGraph`)."""
    g = _GRAPHS.get(world)
    if g is None:
        base = world.base
        if world.robot_radius_m == 0 and not world.extra_obstacles:
            g = _grid_graph(world)
        elif (
            base is not None
            and world.extra_obstacles
            and base.robot_radius_m == world.robot_radius_m > 0
            and not base.extra_obstacles
        ):
            g = VersionGraph.of(world, visibility_graph(base))
        else:
            g = _polygon_graph(world)
        _GRAPHS[world] = g
    return g


def _inflation(world: PlanningWorld) -> float:
    return world.robot_radius_m * (1 + 1e-6) + 1e-9  # `_polygon_graph`'s


class VersionGraph(VisibilityGraph):
    """A map version's graph from its base map's (the module docstring): nodes [0, n_base) are the base
    graph's nodes outside the discovered obstacles (`base_ids`: their ids there), the rest the
    discovered obstacles' free vertices."""

    base: VisibilityGraph
    base_ids: IntArray
    to_version: IntArray  # base node id -> version node id (-1: dropped)
    n_base: int
    extra_obstacles: tuple[Obstacle, ...]
    radius_m: float
    _sees_extra: npt.NDArray[np.bool_] | None
    _extra_boxes: FloatArray  # (E, 4) x0, y0, x1, y1 of each discovered obstacle, grown by the radius

    @classmethod
    def of(cls, world: PlanningWorld, base: VisibilityGraph) -> VersionGraph:
        extras = world.extra_obstacles
        keep = validate.points_clear_of_obstacles(extras, base.nodes, world.robot_radius_m)
        base_ids = np.flatnonzero(keep)
        polys = [ob if isinstance(ob, ConvexPolygon) else ob.as_polygon(16) for ob in extras]
        polys = [p.inflated(_inflation(world), max_corner_step_rad=DEFAULT_CORNER_STEP_RAD) for p in polys]
        verts = [p.vertices for p in polys]
        v = np.concatenate(verts)
        prev = np.concatenate([np.roll(p, 1, axis=0) for p in verts]) - v
        nxt = np.concatenate([np.roll(p, -1, axis=0) for p in verts]) - v
        free = world.points_free(v)
        g = cls(
            np.concatenate([base.nodes[base_ids], v[free]]),
            np.concatenate([base.e1[base_ids], prev[free]]),
            np.concatenate([base.e2[base_ids], nxt[free]]),
            world.segments_free,
            base.stage_m,
        )
        g.known = None  # rows come from the base graph's or in full, not from a pair table
        g.base, g.base_ids, g.n_base, g.extra_obstacles = base, base_ids, len(base_ids), extras
        g.to_version = np.full(len(base.nodes), -1, dtype=np.int64)
        g.to_version[base_ids] = np.arange(len(base_ids))
        g.radius_m = world.robot_radius_m
        g._sees_extra = None  # (N, E), on the first row asked for
        margin = world.robot_radius_m + 2 * validate.TOL_M
        g._extra_boxes = np.array([ob.bounds() for ob in extras], dtype=float).reshape(-1, 4)
        g._extra_boxes += np.array([-margin, -margin, margin, margin])
        return g

    def row(self, i: int) -> tuple[IntArray, FloatArray]:
        r = self.rows.get(i)
        if r is not None:
            return r
        src = self.nodes[i]
        if self._sees_extra is None:
            self._sees_extra = self._extra_pairs()
        if i >= self.n_base:  # a discovered obstacle's vertex: every node that sees it
            seen = np.flatnonzero(self._sees_extra[:, i - self.n_base])
        else:  # the base row, less what the discovered obstacles block, plus their vertices
            nb, _ = self.base.row(int(self.base_ids[i]))
            nb = self.to_version[nb]
            nb = nb[nb >= 0]
            ok = self._clear_of_extras(src, self.nodes[nb])
            seen = np.union1d(nb[ok], self.n_base + np.flatnonzero(self._sees_extra[i]))
        r = (seen, np.hypot(*(self.nodes[seen] - src).T))
        self.rows[i] = r
        return r

    def _clear_of_extras(self, src: FloatArray, ends: FloatArray) -> npt.NDArray[np.bool_]:
        """(K,) the segments from `src` (2,) to `ends` (K, 2) keep the radius from every discovered
        obstacle; exact tests only for the segments and obstacles whose bounding boxes meet."""
        ok = np.ones(len(ends), dtype=np.bool_)
        if not len(ends):
            return ok
        lo, hi = np.minimum(src, ends), np.maximum(src, ends)
        b = self._extra_boxes
        meet = (lo[:, None, 0] <= b[None, :, 2]) & (hi[:, None, 0] >= b[None, :, 0])
        meet &= (lo[:, None, 1] <= b[None, :, 3]) & (hi[:, None, 1] >= b[None, :, 1])
        rows = np.flatnonzero(meet.any(1))
        if len(rows):
            obstacles = [self.extra_obstacles[k] for k in np.flatnonzero(meet[rows].any(0))]
            ok[rows] = validate.segments_clear_of_obstacles(
                obstacles, np.broadcast_to(src, (len(rows), 2)), ends[rows], self.radius_m
            )
        return ok

    def from_point(self, xy: FloatArray) -> tuple[IntArray, FloatArray]:
        """`VisibilityGraph.from_point`, from the base graph's row of the point (kept there across map
        versions: the fleet's goals are its stations, asked for again and again) less what the
        discovered obstacles block, plus the tangent, visible discovered vertices."""
        key = (float(xy[0]), float(xy[1]))
        r = self.point_rows.get(key)
        if r is not None:
            return r
        nb, _ = self.base.from_point(xy)
        nb = self.to_version[nb]
        nb = nb[nb >= 0]
        src = np.asarray(xy, dtype=float)
        ok = self._clear_of_extras(src, self.nodes[nb])
        extra = np.arange(self.n_base, len(self.nodes))
        extra = extra[self.tangent(src, extra)]  # a few: one segment test, no staged pieces
        extra = extra[self.segments_free(np.broadcast_to(src, (len(extra), 2)), self.nodes[extra])]
        seen = np.union1d(nb[ok], extra)
        r = self.point_rows[key] = (seen, np.hypot(*(self.nodes[seen] - src).T))
        return r

    def _extra_pairs(self) -> npt.NDArray[np.bool_]:
        """(N, E) node i sees the discovered obstacles' vertex j along a line tangent at both: every
        such pair of the version in one segment test."""
        n, e = len(self.nodes), len(self.nodes) - self.n_base
        grid_a, grid_b = np.meshgrid(np.arange(n), self.n_base + np.arange(e), indexing="ij")
        a, b = grid_a.ravel(), grid_b.ravel()
        d = self.nodes[b] - self.nodes[a]
        pair = np.hypot(d[:, 0], d[:, 1]) > 0  # a node and itself, or two that coincide: no edge
        a, b = a[pair], b[pair]
        tangent = self._tangent_at(b, self.nodes[a]) & self._tangent_at(a, self.nodes[b])
        a, b = a[tangent], b[tangent]
        out = np.zeros((n, e), dtype=np.bool_)
        if len(a):
            free = self.segments_free(self.nodes[a], self.nodes[b])
            out[a[free], b[free] - self.n_base] = True
        return out

    def _tangent_at(self, at: IntArray, other: FloatArray) -> npt.NDArray[np.bool_]:
        """(K,) the line from node `at[k]` to the point `other[k]` is tangent at node `at[k]`."""
        rel = other - self.nodes[at]
        e1, e2 = self.e1[at], self.e2[at]
        c1 = rel[:, 0] * e1[:, 1] - rel[:, 1] * e1[:, 0]
        c2 = rel[:, 0] * e2[:, 1] - rel[:, 1] * e2[:, 0]
        scale = np.einsum("ij,ij->i", rel, rel) * np.hypot(*e1.T) * np.hypot(*e2.T)
        out: npt.NDArray[np.bool_] = c1 * c2 >= -TANGENT_TOL * scale
        return out
