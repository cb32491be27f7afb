"""The loop's replanning stage: which robots need a route, and the routes decided for them.

Three ways to a route. A new goal is answered at once by the "repair" planner (`answer_goals`, with
`fast_goals`). A map change (`on_map_change`, from the fusion stage's `MapChange`) is checked
against the routes near the area it newly blocked; each route it blocks is asked to be replanned and,
with `fast_repair`, repaired at once by the "repair" planner (edge_server.planning.repair; a local
detour round the change where one is near, edge_server.detour). The planning
tick (`start`, then `collect`) hands every ready robot's problem to the planner runner as one batch and
takes the results when they are done. Both return `RouteDecision`s; the send stage publishes them. Works
from the loop thread only; the runner (edge_server.planner_runner) is where the planner runs.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Sequence
from typing import Protocol

import numpy as np

from edge_server.config import PlanningConfig
from edge_server.detour import REACH, DetourJob, LocalDetours, free_start
from edge_server.fleet_state import FleetState, Radii
from edge_server.fusion import MapChange
from edge_server.planner_runner import PlannerRunner
from edge_server.planning import PlanningWorld, PlanProblem
from edge_server.planning.lanes import lane_planner
from edge_server.planning.separation import TimedPath
from edge_server.routes import ReplanReason, RobotPlan, RouteConfig, RouteDecision, route_cause
from shared.maps.lanes import Lane

log = logging.getLogger(__name__)


GOALS_A_CALL = 2  # new goals' quick routes planned together (`answer_goals`)
SLOW_REROUTE_MS = 30.0
"""A map change whose check and repair take longer than this is logged with its parts."""


class MapSource(Protocol):
    """The fused map as the replanner reads it (edge_server.fusion.FusedMap)."""

    @property
    def version(self) -> int: ...

    @property
    def resolution_m(self) -> float: ...

    def planning_world(self, robot_radius_m: float) -> PlanningWorld: ...


class CountsPlans(Protocol):
    """Where planning ticks are counted (edge_server.metrics.EdgeMetrics)."""

    def on_plan(self, n_requests: int, duration_s: float, fast_s: float | None = None) -> None: ...

    def on_quick(self, n_problems: int, duration_s: float) -> None: ...


class Replanner:
    """Decides the routes of the robots in `state` (the module docstring)."""

    def __init__(
        self,
        state: FleetState,
        *,
        fusion: MapSource,
        runner: PlannerRunner,
        metrics: CountsPlans,
        cfg: PlanningConfig,
        routes: RouteConfig,
        radii: Radii,
        lanes: Sequence[Lane] = (),
    ) -> None:
        self._state = state
        self._fusion = fusion
        self._runner = runner
        self._metrics = metrics
        self._cfg = cfg
        self._routes = routes
        self._radii = radii
        self._repairer = lane_planner("repair", lanes)
        self._local = LocalDetours(lane_planner("repair", lanes, reach=REACH)) if cfg.local_repair else None
        # the tick in flight: its robots, where each stood, its request and goal; its map version, start
        self._goal_tried: dict[str, int] = {}  # robot -> the goal stamp `answer_goals` last tried
        self._tick_ids: list[str] = []
        self._tick_starts: list[tuple[float, float]] = []
        self._tick_causes: list[tuple[ReplanReason | None, int]] = []
        self._tick_goals: list[str] = []
        self._tick_meta: tuple[int, int] = (0, 0)  # (map version, started ns)

    # ---- map changes ----------------------------------------------------------------------------------
    def on_map_change(self, change: MapChange, now: int) -> list[RouteDecision]:
        """Check the routes near the area `change` newly blocked against the new map; request a replan of
        those it blocks, and repair them at once (`fast_repair`). Only a route's segments near the area
        are checked: the rest were valid on the map the route was checked against last, and only these
        cells changed since. All the routes' segments go into one exact check, and all blocked routes
        into one repair: the exact tests cost mostly per call, and the last robot of a burst waits for
        the whole burst."""
        if change.blocked_m is None:
            return []  # cells were only cleared: no route can have become blocked
        t0 = time.perf_counter()
        world = self._fusion.planning_world(self._radii.default_m)
        t1 = time.perf_counter()
        blocked = self._blocked(world, change.blocked_m)
        t2 = time.perf_counter()
        for rid in blocked:
            log.info("map v%d blocks the route of %s: replanning", change.version, rid)
            self._state.plans[rid].request(ReplanReason.MAP, change.cause_ns)
        decisions = (
            self.repair(blocked, world, now, change.cause_ns, area=self._grown(change.blocked_m))
            if blocked and self._cfg.fast_repair
            else []
        )
        if (took_ms := 1e3 * (time.perf_counter() - t0)) > SLOW_REROUTE_MS:  # where a sighting's route waited
            log.info(
                "map v%d rerouted in %.1f ms: world %.1f, %d blocked route(s) found in %.1f, repair %.1f",
                change.version,
                took_ms,
                1e3 * (t1 - t0),
                len(blocked),
                1e3 * (t2 - t1),
                took_ms - 1e3 * (t2 - t0),
            )
        return decisions

    def _grown(self, area: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """`area` grown by a robot radius and a cell: a route the new cells can block passes within it."""
        reach = self._radii.default_m + self._fusion.resolution_m
        return (area[0] - reach, area[1] - reach, area[2] + reach, area[3] + reach)

    def _blocked(self, world: PlanningWorld, area: tuple[float, float, float, float]) -> list[str]:
        """The robots whose rest of route passes through `area` and is not free on `world`."""
        x0, y0, x1, y1 = self._grown(area)
        near_ids: list[str] = []
        starts: list[np.ndarray] = []
        ends: list[np.ndarray] = []
        for rid, plan in self._state.plans.items():
            rec = self._state.registry.peek(rid)
            line = plan.polyline()
            if line is None or rec is None or rec.pose is None or plan.goal_reached_ns:
                continue
            bx0, by0, bx1, by1 = line.bounds
            if bx0 > x1 or bx1 < x0 or by0 > y1 or by1 < y0:
                continue  # the whole route's box misses the area (most routes): none of its rest can meet it
            rest = plan.rest_of_route(rec.pose.x_m, rec.pose.y_m)
            if len(rest) < 2:
                continue
            a, b = rest[:-1], rest[1:]
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            near = (lo[:, 0] <= x1) & (hi[:, 0] >= x0) & (lo[:, 1] <= y1) & (hi[:, 1] >= y0)
            if near.any():  # else no segment's box meets the changed area: none of them can be blocked
                near_ids.append(rid)
                starts.append(a[near])
                ends.append(b[near])
        if not near_ids:
            return []
        free = world.segments_free(np.concatenate(starts), np.concatenate(ends))
        per_route = np.split(free, np.cumsum([len(a) for a in starts])[:-1])
        return [rid for rid, ok in zip(near_ids, per_route, strict=True) if not ok.all()]

    def repair(
        self,
        robot_ids: list[str],
        world: PlanningWorld,
        now: int,
        cause_ns: int,
        *,
        area: tuple[float, float, float, float] | None = None,
    ) -> list[RouteDecision]:
        """A valid detour on `world` for each robot whose route a map change blocked, from where the
        robot is; the planning tick then refines it. With the changed `area` (grown: `_grown`) and
        `local_repair`, a local detour round it onto the rest of the route (edge_server.detour) where
        one is found, else the "repair" planner's route to the goal. `cause_ns` is the stamp of the
        sighting that made the change: the detour answers it, also when a robot had another request
        pending (a new goal's, whose stamp is older)."""
        decisions = []
        if area is not None and self._local is not None:
            jobs = [
                DetourJob(rid, here, free_start(world, here), plan.rest_of_route(*here))
                for rid, plan, here in self._posed(robot_ids)
                if plan.waypoints is not None
            ]
            cause, version = route_cause(ReplanReason.MAP, cause_ns), self._fusion.version
            t0 = time.perf_counter()
            local = self._local.plan(world, jobs, area)
            if jobs:
                self._metrics.on_quick(len(jobs), time.perf_counter() - t0)
            for rid, path in local.items():
                decisions.append(RouteDecision(rid, path, version, cause_ns, cause=cause, repair=True))
            done = {d.robot_id for d in decisions}
            robot_ids = [rid for rid in robot_ids if rid not in done]
        full = self._quick(robot_ids, world, ReplanReason.MAP, dict.fromkeys(robot_ids, cause_ns))
        return decisions + full

    def answer_goals(self, now: int) -> list[RouteDecision]:
        """A route at once for every alive robot whose new goal waits for one, by the "repair" planner
        (milliseconds, in this thread: a goal is answered within the loop pass that took it, not a
        planning tick later), the oldest first, `GOALS_A_CALL` a call until `goals_budget_s` is spent
        (the rest in the next passes); the planning tick then refines it with its planner and the other
        robots' routes. Each answers its goal's stamp, so the goal-to-route latency is this route's."""
        goals = [rid for rid, plan in self._state.plans.items() if plan.pending is ReplanReason.GOAL]
        if not goals:  # every loop pass asks: most find none, at the cost of one look per plan
            return []
        alive = set(self._state.registry.alive_ids())
        plans = self._state.plans
        waiting = {
            rid: plans[rid].pending_cause_ns for rid in goals if rid in alive and plans[rid].ready(now)
        }
        if not waiting:
            return []
        world = self._fusion.planning_world(self._radii.default_m)
        decisions: list[RouteDecision] = []
        # the oldest first; a goal the quick planner could not answer is left to the tick, not tried again
        order = sorted(
            (r for r in waiting if self._goal_tried.get(r) != waiting[r]), key=lambda r: (waiting[r], r)
        )
        t0 = time.perf_counter()
        for k in range(0, len(order), GOALS_A_CALL):  # the rest wait a pass: a sighting is taken between
            chunk = order[k : k + GOALS_A_CALL]
            self._goal_tried.update((rid, waiting[rid]) for rid in chunk)
            decisions += self._quick(chunk, world, ReplanReason.GOAL, waiting)
            if time.perf_counter() - t0 > self._cfg.goals_budget_s:
                break
        return decisions

    def _posed(self, robot_ids: Sequence[str]) -> Iterator[tuple[str, RobotPlan, tuple[float, float]]]:
        """Each of `robot_ids` whose pose is known: its id, plan and position."""
        for rid in robot_ids:
            if (rec := self._state.registry.peek(rid)) is not None and rec.pose is not None:
                yield rid, self._state.plans[rid], (rec.pose.x_m, rec.pose.y_m)

    def _untried_goal(self, rid: str) -> bool:
        plan = self._state.plans[rid]
        return plan.pending is ReplanReason.GOAL and self._goal_tried.get(rid) != plan.pending_cause_ns

    def _quick(
        self, robot_ids: list[str], world: PlanningWorld, reason: ReplanReason, causes: dict[str, int]
    ) -> list[RouteDecision]:
        """The "repair" planner's routes for `robot_ids` from where each is, answering `reason` stamped
        `causes[rid]`: decisions marked `repair` (the planning tick refines them)."""
        todo = [
            (rid, here, PlanProblem(free_start(world, here), (plan.goal.x_m, plan.goal.y_m)))
            for rid, plan, here in self._posed(robot_ids)
            if plan.goal is not None
        ]
        if not todo:
            return []
        t0 = time.perf_counter()
        results = self._repairer.plan(world, [problem for *_, problem in todo])
        took_s = time.perf_counter() - t0
        self._metrics.on_quick(len(todo), took_s)
        decisions = []
        for (rid, here, _), res in zip(todo, results, strict=True):
            if not res.ok:  # the planning tick will try with its planner (and say why it fails)
                continue
            path = res.waypoints
            waypoints = path if np.allclose(path[0], here) else np.vstack([here, path])
            cause_ns = causes[rid]
            decisions.append(
                RouteDecision(
                    rid,
                    waypoints,
                    self._fusion.version,
                    cause_ns,
                    cause=route_cause(reason, cause_ns),
                    repair=True,
                )
            )
        log.debug("quick routes (%s) for %d robot(s) in %.1f ms", reason, len(todo), 1e3 * took_s)
        return decisions

    # ---- the planning tick ------------------------------------------------------------------------------
    def start(self, now: int) -> None:
        """Hand every ready robot's problem to the planner runner as one batch (one tick in flight); a
        new goal `answer_goals` has not tried yet (left for the next pass by its budget) waits for it."""
        alive = set(self._state.registry.alive_ids())
        ready = []
        for rid, plan in sorted(self._state.plans.items()):
            rec = self._state.registry.peek(rid)
            untried = self._cfg.fast_goals and self._untried_goal(rid)
            if rid in alive and rec is not None and rec.pose is not None and plan.ready(now) and not untried:
                ready.append((rid, plan, rec.pose))
        if not ready:
            return
        world = self._fusion.planning_world(self._radii.default_m)
        problems = []
        shared: dict[tuple[str, float], TimedPath] = {}  # each robot's route once a tick, not once a problem
        for rid, plan, pose in ready:
            assert plan.goal is not None
            start = free_start(world, (pose.x_m, pose.y_m))
            problems.append(self.problem(rid, start, (plan.goal.x_m, plan.goal.y_m), shared=shared))
        self._tick_ids = [rid for rid, _, _ in ready]
        self._tick_starts = [(pose.x_m, pose.y_m) for _, _, pose in ready]
        self._tick_goals = [plan.goal.goal_id if plan.goal else "" for _, plan, _ in ready]
        self._tick_causes = [plan.take_request() for _, plan, _ in ready]
        self._tick_meta = (self._fusion.version, now)
        self._runner.submit(world, self._fusion.version, problems)

    def problem(
        self,
        rid: str,
        start: tuple[float, float],
        goal: tuple[float, float],
        *,
        shared: dict[tuple[str, float], TimedPath] | None = None,
    ) -> PlanProblem:
        """The planning problem of robot `rid`; with separation on, every other live robot enters it as a
        TimedPath (the rest of its current route from where it is, or the spot where it stands). The
        problems of one tick pass one `shared` dict: a robot's TimedPath for a given distance is built
        once in it and used by every problem (50 robots' problems had 2450 built, a fifth of a second
        of the loop at the first tick)."""
        cfg, registry = self._cfg, self._state.registry
        shared = {} if shared is None else shared
        avoid: list[TimedPath] = []
        if cfg.separation:
            for other in registry.alive_ids():
                if other == rid:
                    continue
                radius = self._radii(rid) + self._radii(other) + cfg.separation_margin_m
                timed = shared.get((other, radius))
                if timed is None:
                    timed = self._timed_path(other, radius)
                    if timed is None:
                        continue
                    shared[(other, radius)] = timed
                avoid.append(timed)
        return PlanProblem(start=start, goal=goal, avoid=tuple(avoid), speed_mps=cfg.speed_mps)

    def _timed_path(self, rid: str, radius_m: float) -> TimedPath | None:
        """Robot `rid` as another robot's problem sees it (`problem`); None before its first pose."""
        rec = self._state.registry.peek(rid)
        if rec is None or rec.pose is None:
            return None
        here = np.array([rec.pose.x_m, rec.pose.y_m])
        plan = self._state.plans.get(rid)
        waypoints = here[None, :]
        if plan is not None and plan.waypoints is not None and not plan.goal_reached_ns:
            rest = plan.rest_of_route(rec.pose.x_m, rec.pose.y_m)
            waypoints = np.vstack([here, rest]) if len(rest) else waypoints
        return TimedPath(waypoints, speed_mps=self._cfg.speed_mps, radius_m=radius_m)

    def collect(self, now: int) -> list[RouteDecision]:
        """The finished tick's routes that are still for the robot's goal and valid on the current map; a
        failure backs off, a route a newer map blocks is planned again."""
        fut = self._runner.take_done()
        if fut is None:
            return []
        version, started = self._tick_meta
        try:
            results = fut.result()
        except Exception:
            log.exception("planning failed")
            results = []
        fast_s = next((r.info.get("fast_time_s") for r in results if r is not None), None)
        self._metrics.on_plan(len(self._tick_ids), (now - started) / 1e9, fast_s)
        done = []  # (tick index, result) of the routes still for their robot's goal
        for i, rid in enumerate(self._tick_ids):
            plan = self._state.plans[rid]
            res = results[i] if i < len(results) else None
            if res is None or not res.ok:
                why = res.failure.value if res is not None else "error"
                log.warning(
                    "no route for %s to goal %s: %s", rid, plan.goal.goal_id if plan.goal else "-", why
                )
                plan.failed(now, self._routes)
            elif plan.goal is None or plan.goal.goal_id != self._tick_goals[i]:
                pass  # the goal changed while this was planned: the new one is pending
            elif plan.resolved_ns < started:  # else a way out of a deadlock came since: this leads back in
                done.append((i, res))
        if version != self._fusion.version and done:
            # planned on an older map: send those still valid on the current one (all checked in one
            # exact test: 50 routes one by one held the loop 90 ms), plan the others again
            current = self._fusion.planning_world(self._radii.default_m)
            valid = current.paths_valid([res.waypoints for _, res in done])
            for (i, _), ok in zip(done, valid, strict=True):
                if not ok:
                    reason, cause = self._tick_causes[i]
                    self._state.plans[self._tick_ids[i]].request(reason or ReplanReason.MAP, cause)
            done = [d for d, ok in zip(done, valid, strict=True) if ok]
        decisions = []
        for i, res in done:
            rid, (reason, cause) = self._tick_ids[i], self._tick_causes[i]
            start = np.asarray([self._tick_starts[i]])
            waypoints = (
                res.waypoints
                if np.allclose(res.waypoints[0], start[0])
                else np.vstack([start, res.waypoints])
            )
            log.debug("route for %s (%s): %.1f m, %d waypoints", rid, reason, res.length_m, len(waypoints))
            cause_ns = cause if reason is not None else 0
            decisions.append(
                RouteDecision(rid, waypoints, version, cause_ns, cause=route_cause(reason, cause_ns))
            )
        return decisions


__all__ = ["CountsPlans", "MapSource", "Replanner"]
