"""Deadlock resolution: a robot that makes no progress next to other robots gets a way out at once.

Two robots that meet head-on in an aisle one robot wide (1.5 m with a 0.3 m safety distance) stop in
front of each other and stay there: each one's avoidance and safety distance hold it, and its planner
(which plans through the other robots) sends it the same route again. The edge sees this as a robot
marked blocked (`RobotPlan.check_progress`: under `RouteConfig.blocked_progress_m` in `blocked_s`).
Before the planning tick plans such a robot again, `DeadlockResolver.resolve` looks at the robots that
hold it (their discs within `reach_m` of its own). Only one robot of a deadlock acts: the robot gives
way to a stuck holder standing on its goal (that one must leave first), and to stuck holders with
priority over it; to any stuck holder once it has waited `force_s` (the weaker ones found no way out);
and it may go round a holder that is not stuck (a robot it cannot wait for). A robot with priority over
every stuck holder waits for them. One that gives way, lowest priority first:

1. **Detour.** It plans the robot to its goal with every holder standing where it is (a disc grown by
   the safety distance), by the quick "repair" planner. A route exists when the deadlock has another
   way round: out of the aisle's other end, through the next aisle. It is sent as planned, not refined
   (the planner would route it through the holders again).
2. **Yield.** Else it backs off to a refuge: the nearest cell it can reach, past the holders, whose
   centre is clear of the next `lookahead_m` of route of the robot it yields to by both radii, the
   safety distance and `clear_m`. Its route ends with a stub that is never released, so it holds at the
   refuge (it does not arrive) until that robot has passed the way it backed off along (at most
   `hold_s`); then it is planned again.

Priority goes to the older goal (first come, first served; a robot's priority rises the longer it
waits, so no robot yields for ever), then to the smaller id. Robots given a way out in a pass hold no
one else in it. With no holder near, or no way out, the robot is left to the planning tick.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from edge_server.fleet_state import FleetState, Radii
from edge_server.planning import PlanningWorld, PlanProblem
from edge_server.planning.lanes import lane_planner
from edge_server.routes import RELEASE_STUB_M, ReplanReason, RouteDecision, remaining_route
from shared.geometry import Circle
from shared.maps.lanes import Lane


class CountsResolutions(Protocol):
    """Where resolutions are counted (edge_server.metrics.EdgeMetrics)."""

    def on_resolution(self, kind: str) -> None: ...


class WorldSource(Protocol):
    """The fused map as the resolver reads it (edge_server.fusion.FusedMap)."""

    @property
    def version(self) -> int: ...

    def planning_world(self, robot_radius_m: float) -> PlanningWorld: ...


log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DeadlockConfig:
    """How blocked robots are given a way out (the module docstring)."""

    enabled: bool = True
    reach_m: float = 2.0  # robots whose disc comes within this of a blocked robot's hold it
    safety_m: float = 0.3  # a holder's disc is grown by this for the detour and the refuge
    lookahead_m: float = 12.0  # the part of the priority robot's route a refuge must be clear of
    clear_m: float = 0.2  # a refuge's extra clearance from that route
    refuge_reach_m: float = 30.0  # a refuge is at most this far (along the grid)
    stuck_s: float = 3.0  # a holder that has not moved for this long is stuck too
    force_s: float = 20.0  # a robot stuck this long gives way even to weaker holders (they found none)
    hold_s: float = 60.0  # a yielding robot holds at most this long, then is planned again


@dataclass(frozen=True)
class Resolution:
    """What the resolver did for one blocked robot: "detour" or "yield" (to `to_robot`)."""

    robot_id: str
    kind: str
    to_robot: str = ""


class DeadlockResolver:
    """Gives blocked robots a way out (the module docstring); from the loop thread only."""

    def __init__(
        self,
        state: FleetState,
        *,
        fusion: WorldSource,
        radii: Radii,
        metrics: CountsResolutions | None = None,
        cfg: DeadlockConfig | None = None,
        lanes: Sequence[Lane] = (),
    ) -> None:
        self._state = state
        self._metrics = metrics
        self._fusion = fusion
        self._radii = radii
        self.cfg = cfg or DeadlockConfig()
        self._repair = lane_planner("repair", lanes)  # the scenario's one-way lanes kept
        self._lanes = tuple(lanes)  # no refuge in one: a robot holding there would block the lane
        self.resolved: list[Resolution] = []  # the latest first, at most 100 (for the reports)
        self.counts: dict[str, int] = {"detour": 0, "yield": 0, "released": 0}
        # yielding robot -> (the robot it yields to, the way it backed off along)
        self._yields: dict[str, tuple[str, FloatArray]] = {}

    def priority(self, rid: str) -> tuple[int, str]:
        """Smaller is stronger: the goal's stamp (older first), then the id."""
        goal = self._state.plans[rid].goal
        return (goal.stamp_ns if goal is not None else 2**63, rid)

    def resolve(self, now: int) -> list[RouteDecision]:
        """A way out for every ready robot marked blocked with a holder near it (module docstring)."""
        if not self.cfg.enabled:
            return []
        plans, registry = self._state.plans, self._state.registry
        if self._yields:
            self._release(now)
        blocked = [r for r, p in plans.items() if p.pending is ReplanReason.BLOCKED and p.ready(now)]
        if not blocked:
            return []
        world, version = self._fusion.planning_world(self._radii.default_m), self._fusion.version
        where: dict[str, tuple[float, float]] = {}
        for rid in registry.alive_ids():
            rec = registry.peek(rid)
            if rec is not None and rec.pose is not None:
                where[rid] = (rec.pose.x_m, rec.pose.y_m)
        moved: set[str] = set()
        decisions = []
        for rid in sorted((r for r in blocked if r in where), key=self.priority, reverse=True):
            holders = [o for o in self._holders(rid, where) if o not in moved]
            if not holders:
                continue  # nothing near holds it: the planning tick plans it again
            gives_way = self._gives_way_to(rid, holders, where, now)
            if not gives_way:
                continue  # it has priority over every holder, and they are stuck: they give way
            decision = self._detour(rid, holders, where, world, version) or self._yield(
                rid, gives_way, holders, where, world, version, now
            )
            if decision is None:
                continue
            moved.add(rid)
            decisions.append(decision)
        return decisions

    def _gives_way_to(
        self, rid: str, holders: list[str], where: dict[str, tuple[float, float]], now: int
    ) -> list[str]:
        """The holders `rid` gives way to, the one it yields to first: a stuck holder standing on its
        goal, then the stuck holders with priority over it; all stuck holders once it has waited
        `force_s` (the weaker ones found no way out); empty when it has priority over every stuck
        holder. A holder that is not stuck is one it cannot wait for: that only allows a detour."""
        plan = self._state.plans[rid]
        assert plan.goal is not None
        goal = (plan.goal.x_m, plan.goal.y_m)
        stuck = [o for o in holders if self._stuck(o, now)]
        over = [o for o in stuck if _under(goal, where[o], self._radii(o) + self.cfg.safety_m)]
        mine = self.priority(rid)
        stronger = [o for o in stuck if o not in over and self.priority(o) < mine]
        out = over + sorted(stronger, key=self.priority)
        if not out and plan.stalled_s(now) >= self.cfg.force_s:
            out = sorted(stuck, key=self.priority)
        if not out and len(stuck) < len(holders):
            return [""]  # only a detour round a holder that is not stuck
        return out

    def _release(self, now: int) -> None:
        """End the holds of the yielding robots whose priority robot has passed: no part of its next
        `lookahead_m` of route comes within the clearance of the way the yielding robot backed off
        along (or it is gone, or reached its goal). Each is planned again at once."""
        plans = self._state.plans
        for rid, (to, way) in list(self._yields.items()):
            plan = plans.get(rid)
            if plan is None or not plan.held or not plan.holding(now):
                del self._yields[rid]  # it has another route now, or its hold ran out
                continue
            if self._still_to_pass(rid, to, way):
                continue
            del self._yields[rid]
            plan.hold_until_ns = plan.retry_after_ns = now
            self._count("released")
            log.info("%s: %s has passed, the hold ends", rid, to)

    def _still_to_pass(self, rid: str, to: str, way: FloatArray) -> bool:
        """Whether robot `to` (alive, with an unreached goal) still has to pass the way `rid` backed off
        along: its next `lookahead_m` of route comes within both radii and the safety distance of it."""
        rec, other = self._state.registry.peek(to), self._state.plans.get(to)
        if rec is None or not rec.alive or rec.pose is None or other is None:
            return False
        if other.goal is None or other.goal_reached_ns:
            return False
        route = self._route_of(to, (rec.pose.x_m, rec.pose.y_m))
        clear = self._radii(rid) + self._radii(to) + self.cfg.safety_m
        return float(distance_to_polyline(way, route).min()) < clear

    def _holders(self, rid: str, where: dict[str, tuple[float, float]]) -> list[str]:
        x, y = where[rid]
        own = self._radii(rid)
        return [
            o
            for o, (ox, oy) in where.items()
            if o != rid and math.hypot(ox - x, oy - y) - own - self._radii(o) < self.cfg.reach_m
        ]

    def _world_with(
        self, world: PlanningWorld, holders: list[str], where: dict[str, tuple[float, float]]
    ) -> PlanningWorld:
        """`world` with each holder standing where it is, its disc grown by 0.9 of the safety distance (the
        blocked robot, of the planned radius, keeps the full distance now, and must stay outside)."""
        return world.plus([Circle(*where[o], self._radii(o) + 0.9 * self.cfg.safety_m) for o in holders])

    def _detour(
        self,
        rid: str,
        holders: list[str],
        where: dict[str, tuple[float, float]],
        world: PlanningWorld,
        version: int,
    ) -> RouteDecision | None:
        plan = self._state.plans[rid]
        assert plan.goal is not None
        goal = (plan.goal.x_m, plan.goal.y_m)
        around = self._world_with(world, holders, where)
        here = where[rid]
        if not around.point_free(goal) or not around.point_free(here):
            return None
        res = self._repair.plan(around, [PlanProblem(here, goal)])[0]
        if not res.ok:
            return None
        self._done(Resolution(rid, "detour"))
        plan.take_request()
        log.info("%s is blocked by %s: detour of %.1f m", rid, ",".join(holders), res.length_m)
        return RouteDecision(rid, _from(here, res.waypoints), version, resolution=True)

    def _yield(
        self,
        rid: str,
        gives_way: list[str],
        holders: list[str],
        where: dict[str, tuple[float, float]],
        world: PlanningWorld,
        version: int,
        now: int,
    ) -> RouteDecision | None:
        plan = self._state.plans[rid]
        to = gives_way[0]
        if not to:
            return None  # no stuck holder to yield to
        around = self._world_with(world, holders, where)
        here = where[rid]
        if not around.point_free(here):
            return None
        route = self._route_of(to, where[to])
        clear = self._radii(rid) + self._radii(to) + self.cfg.safety_m + self.cfg.clear_m
        r = self._radii(rid)
        keep_out = [(x0 - r, y0 - r, x1 + r, y1 + r) for x0, y0, x1, y1 in (ln.box for ln in self._lanes)]
        refuge = nearest_refuge(around, here, route, clear, self.cfg.refuge_reach_m, keep_out=keep_out)
        if refuge is None:
            log.info("%s is blocked by %s and yields to %s, but has no refuge", rid, ",".join(holders), to)
            return None
        res = self._repair.plan(around, [PlanProblem(here, refuge)])[0]
        if not res.ok:
            return None
        way = _from(here, res.waypoints)
        path = with_stub(way)
        self._yields[rid] = (to, way)
        plan.take_request()
        plan.failures = 0
        plan.retry_after_ns = now + int(self.cfg.hold_s * 1e9)
        plan.request(ReplanReason.RETRY)  # planned again when the hold ends
        self._done(Resolution(rid, "yield", to))
        log.info("%s yields to %s: %.1f m to a refuge at (%.1f, %.1f)", rid, to, res.length_m, *refuge)
        return RouteDecision(rid, path, version, hold_s=self.cfg.hold_s, resolution=True)

    def _stuck(self, rid: str, now: int) -> bool:
        """Whether a robot has an unreached goal, does not hold where it was told to, and has not moved
        for `stuck_s` (or is marked blocked)."""
        plan = self._state.plans.get(rid)
        if plan is None or plan.goal is None or plan.goal_reached_ns or plan.holding(now):
            return False
        return plan.pending is ReplanReason.BLOCKED or plan.stalled_s(now) >= self.cfg.stuck_s

    def _route_of(self, rid: str, xy: tuple[float, float]) -> FloatArray:
        """The next `lookahead_m` of a robot's route from where it is (its position without one)."""
        plan = self._state.plans[rid]
        here = np.asarray([xy], dtype=float)
        if plan.waypoints is None or plan.goal_reached_ns:
            return here
        rest = remaining_route(plan.waypoints, xy, line=plan.polyline())
        path = np.vstack([here, rest]) if len(rest) else here
        seg = np.hypot(*np.diff(path, axis=0).T)
        keep = int(np.searchsorted(np.cumsum(seg), self.cfg.lookahead_m)) + 2
        return path[:keep]

    def _done(self, r: Resolution) -> None:
        self._count(r.kind)
        self.resolved.insert(0, r)
        del self.resolved[100:]

    def _count(self, kind: str) -> None:
        self.counts[kind] += 1
        if self._metrics is not None:
            self._metrics.on_resolution(kind)


def with_stub(path: FloatArray) -> FloatArray:
    """`path` and its stub: a last waypoint `RELEASE_STUB_M` back along its last segment (so on ground the
    path already covers), which a held route never releases."""
    if len(path) < 2:
        return np.vstack([path, path])
    a, b = path[-2], path[-1]
    seg = float(np.hypot(*(b - a)))
    back = a if seg <= RELEASE_STUB_M else b + (a - b) * (RELEASE_STUB_M / seg)
    return np.vstack([path, back])


def _under(goal: tuple[float, float], xy: tuple[float, float], radius_m: float) -> bool:
    return math.dist(goal, xy) < radius_m


def _from(here: tuple[float, float], path: FloatArray) -> FloatArray:
    return path if np.allclose(path[0], here) else np.vstack([here, path])


def nearest_refuge(
    world: PlanningWorld,
    here: tuple[float, float],
    route: FloatArray,
    clear_m: float,
    reach_m: float,
    *,
    keep_out: Sequence[tuple[float, float, float, float]] = (),
) -> tuple[float, float] | None:
    """The centre of the cell nearest `here` along the grid (through cells a graph search may use on
    `world`) at least `clear_m` from the polyline `route` (P, 2), outside every `keep_out` box [x0, y0,
    x1, y1], within `reach_m` of grid path; None when no such cell is reachable."""
    free = ~world.search_blocked
    h, w = free.shape
    col, row = world.cell_of(here)
    if not (0 <= col < w and 0 <= row < h):
        return None
    centres = world.cell_centres()
    far = distance_to_polyline(centres.reshape(-1, 2), route).reshape(h, w) >= clear_m
    cx, cy = centres[..., 0], centres[..., 1]
    for x0, y0, x1, y1 in keep_out:
        far &= ~((cx >= x0) & (cx <= x1) & (cy >= y0) & (cy <= y1))
    res = world.resolution_m
    dist = {(row, col): 0.0}
    todo: deque[tuple[int, int]] = deque([(row, col)])
    best: tuple[float, tuple[int, int]] | None = None
    steps = ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0))
    while todo:  # breadth first by 4-neighbours: the grid distance grows with the queue
        r, c = todo.popleft()
        d = dist[(r, c)]
        if best is not None and d > best[0]:
            break
        if far[r, c] and free[r, c]:
            if best is None or d < best[0]:
                best = (d, (r, c))
            continue
        for dr, dc, step in steps:
            nr, nc = r + dr, c + dc
            if 0 <= nr < h and 0 <= nc < w and free[nr, nc] and (nr, nc) not in dist:
                nd = d + step * res
                if nd <= reach_m:
                    dist[(nr, nc)] = nd
                    todo.append((nr, nc))
    if best is None:
        return None
    r, c = best[1]
    return float(centres[r, c, 0]), float(centres[r, c, 1])


def distance_to_polyline(points: FloatArray, line: FloatArray) -> FloatArray:
    """(N,) each point's distance to the polyline `line` (P, 2); to the point itself when P is 1."""
    line = np.asarray(line, dtype=float).reshape(-1, 2)
    if len(line) == 1:
        single: FloatArray = np.hypot(*(points - line[0]).T)
        return single
    a, b = line[:-1], line[1:]
    ab = b - a
    den = np.maximum((ab**2).sum(1), 1e-12)
    t = np.clip(((points[:, None, :] - a) * ab).sum(-1) / den, 0.0, 1.0)
    near = a + t[..., None] * ab
    out: FloatArray = np.hypot(*(points[:, None, :] - near).transpose(2, 0, 1)).min(1)
    return out


__all__ = ["CountsResolutions", "DeadlockConfig", "DeadlockResolver", "Resolution", "WorldSource"]
