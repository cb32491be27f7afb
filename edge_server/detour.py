"""Local detours for the routes a map change blocked: from the robot to a point of its own route past
the changed area, and the rest of that route kept as it was.

A full repair (a grid search from the robot to its goal) searches the whole map: 25-60 ms per map change
on the large hall's grid on this host under a 50-robot load, and a sighting's route waits for it. A
blocked route needs a new way only round the changed area: `rejoin` finds where the route is clear of it
again (`past_m` beyond its last segment near the area), and the quick planner searches only a disc of
`reach` times that distance (`RepairPlanner(reach=...)`). The spliced route is checked whole on the new
map; a robot whose detour is not found within the disc, or whose spliced route is not valid, gets the
full repair instead. The planning tick refines every repaired route afterwards, as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from edge_server.planning import Planner, PlanningWorld, PlanProblem

FloatArray = npt.NDArray[np.float64]

PAST_M = 2.0  # a detour rejoins its route this far beyond the last segment near the changed area
REACH = 3.0  # the local search's disc: this times the robot's distance to the rejoin point, plus a pad


@dataclass(frozen=True)
class DetourJob:
    """One blocked route: its robot, where the robot is (`here`), the search's start (a free point
    near it), and the rest of its route from `here` on."""

    robot_id: str
    here: tuple[float, float]
    start: tuple[float, float]
    rest: FloatArray


def rejoin(
    rest: FloatArray, area: tuple[float, float, float, float], past_m: float = PAST_M
) -> FloatArray | None:
    """The route from where a detour round `area` (x0, y0, x1, y1) rejoins `rest` (P, 2): `past_m` along
    it beyond where its last segment whose bounding box meets the area leaves the area (that segment's
    start if the segment itself misses it), that point first; the goal alone when less than `past_m` is
    left. None when no segment comes near the area."""
    if len(rest) < 2:
        return None
    x0, y0, x1, y1 = area
    a, b = rest[:-1], rest[1:]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    near = (lo[:, 0] <= x1) & (hi[:, 0] >= x0) & (lo[:, 1] <= y1) & (hi[:, 1] >= y0)
    if not near.any():
        return None
    j = int(np.flatnonzero(near)[-1])
    leaves = _leaves(rest[j], rest[j + 1], area)
    tail = np.vstack([rest[j] + leaves * (rest[j + 1] - rest[j]), rest[j + 1 :]])
    lengths = np.hypot(*np.diff(tail, axis=0).T)
    walked = np.concatenate([[0.0], np.cumsum(lengths)])
    if walked[-1] <= past_m:
        return tail[-1:].copy()
    k = int(np.searchsorted(walked, past_m, side="right")) - 1  # past_m falls on segment k
    t = (past_m - walked[k]) / lengths[k]
    point = tail[k] + t * (tail[k + 1] - tail[k])
    return np.vstack([point, tail[k + 1 :]])


def _leaves(a: FloatArray, b: FloatArray, area: tuple[float, float, float, float]) -> float:
    """The segment parameter t in [0, 1] where a->b last is inside the box `area` (Liang-Barsky); 0 when
    it never is."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for p, q in (
        (-d[0], a[0] - area[0]),
        (d[0], area[2] - a[0]),
        (-d[1], a[1] - area[1]),
        (d[1], area[3] - a[1]),
    ):
        if p == 0.0:
            if q < 0.0:
                return 0.0  # parallel to this side and outside it
            continue
        r = q / p
        if p < 0.0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return 0.0
    return float(t1)


def free_start(world: PlanningWorld, xy: tuple[float, float]) -> tuple[float, float]:
    """`xy` if a robot there is clear of the (inflated) obstacles, else the nearest clear cell centre
    within 1.5 m (a robot brushing a wall still gets a route out), else `xy` (the planner will say why)."""
    if world.point_free(xy):
        return xy
    res = world.resolution_m
    steps = int(1.5 / res) + 1
    offs = (
        np.array([(dx, dy) for dx in range(-steps, steps + 1) for dy in range(-steps, steps + 1)], float)
        * res
    )
    offs = offs[np.argsort(np.hypot(*offs.T))]
    cands = np.asarray(xy) + offs
    idx = np.flatnonzero(world.points_free(cands))
    if len(idx):
        x, y = cands[idx[0]]
        return float(x), float(y)
    return xy


class LocalDetours:
    """Detours round a changed area by `planner` (the quick "repair" planner built with a `reach`), each
    spliced onto the rest of its route (the module docstring)."""

    def __init__(self, planner: Planner, *, past_m: float = PAST_M) -> None:
        self._planner = planner
        self._past_m = past_m

    def plan(
        self, world: PlanningWorld, jobs: Sequence[DetourJob], area: tuple[float, float, float, float]
    ) -> dict[str, FloatArray]:
        """The spliced route of every job whose detour was found and whose whole route is valid on
        `world`, by robot id; the others are left out (they need the full repair)."""
        todo = []
        for job in jobs:
            after = rejoin(job.rest, area, self._past_m)
            if after is not None:
                todo.append((job, after))
        if not todo:
            return {}
        found = self._planner.plan(world, [PlanProblem(job.start, tuple(after[0])) for job, after in todo])
        spliced = [
            (job, np.vstack([res.waypoints, after[1:]]))
            for (job, after), res in zip(todo, found, strict=True)
            if res.ok
        ]
        valid = world.paths_valid([path for _, path in spliced])  # from the search's start, as planned
        out = {}
        for (job, path), ok in zip(spliced, valid, strict=True):
            if ok:  # from where the robot is (the start is a free point near it)
                out[job.robot_id] = path if np.allclose(path[0], job.here) else np.vstack([job.here, path])
        return out


__all__ = ["PAST_M", "REACH", "DetourJob", "LocalDetours", "free_start", "rejoin"]
