"""Tautening: the shortest chain of a free path's own turning points joined by free segments (a DP
over the visible pairs), which removes most of a lattice path's directional error."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import numpy.typing as npt

from edge_server.planning.lattice import segments_free
from edge_server.planning.world import PlanningWorld

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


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
        free = segments_free(world, np.concatenate(starts), np.concatenate(ends))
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
