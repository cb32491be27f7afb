"""The edge's replanning: who needs a route, the batched planning tick on the planner worker, the
quick A* repair of routes a map change blocks, and sending and refreshing (leasing) the routes.

`Replanner` works on its `EdgeServer`'s state from the edge's loop thread only; the planner runs on
one worker (a thread, or with `EdgeConfig.planner_process` a child process below the loop's CPU
priority: `edge_server.planner_worker`) and its results come back through `collect`. While the loop
checks and repairs the routes a map change blocks (the latency-critical path from a sighting to a new
route), the planner gives way: `sa` waits between its iterations (`PlanBudget.give_way`), so the two
do not share the interpreter lock (a thread) or the cores (either) during the repair.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import logging
import threading
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from edge_server.planner_worker import GIVE_WAY_MAX_S, PlannerWorker
from edge_server.planning import PlanBudget, PlanningWorld, PlanProblem, PlanResult
from edge_server.planning.anyangle import tauten_many
from edge_server.planning.gridsearch import grid_paths
from edge_server.planning.separation import TimedPath
from edge_server.routes import ReplanReason, RobotPlan
from shared.codec import encode

if TYPE_CHECKING:
    from edge_server.server import EdgeServer

log = logging.getLogger(__name__)


class Replanner:
    """Plans and sends the routes of `edge`'s robots; holds the planning tick in flight."""

    def __init__(self, edge: EdgeServer) -> None:
        self.edge = edge
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="planner")
        self.inflight: concurrent.futures.Future[list[PlanResult]] | None = None
        self._inflight_ids: list[str] = []
        self._inflight_starts: list[tuple[float, float]] = []
        self._inflight_causes: list[tuple[ReplanReason | None, int]] = []
        self._inflight_goals: list[str] = []
        self._inflight_meta: tuple[int, int] = (0, 0)  # (map version, started ns)
        self._clear = threading.Event()  # set: the planner may run; cleared while the loop repairs
        self._clear.set()
        cfg = edge.cfg
        self.worker = (
            PlannerWorker(cfg.planner, edge.scenario.grid, nice=cfg.planner_nice, threads=cfg.planner_threads)
            if cfg.planner_process
            else None
        )

    def _give_way(self) -> float:
        """The planner's `PlanBudget.give_way`: wait while the loop does urgent work; the seconds waited."""
        if self._clear.is_set():
            return 0.0
        t0 = time.perf_counter()
        self._clear.wait(GIVE_WAY_MAX_S)
        return time.perf_counter() - t0

    @contextlib.contextmanager
    def _urgent(self) -> Iterator[None]:
        """Hold the planner at its next step for the duration (it runs on when this ends)."""
        self._clear.clear()
        if self.worker is not None:
            self.worker.hold()
        try:
            yield
        finally:
            self._clear.set()
            if self.worker is not None:
                self.worker.release()

    def shutdown(self) -> None:
        """Stop the planner worker (a tick in flight is waited for, queued ones are cancelled)."""
        self._clear.set()
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self.worker is not None:
            self.worker.shutdown()

    # ---- fusion-triggered replanning ----------------------------------------------------------------
    def on_fusion(self, now: int) -> None:
        """Fuse what came in; when the map changed, request a replan of every route it blocks (and
        repair those at once with `fast_repair`). The planner gives way meanwhile."""
        edge = self.edge
        if not edge.fusion.update(now):
            return
        area = edge.fusion.last_blocked_bounds_m
        if area is None:
            return  # cells were only cleared: no route can have become blocked
        with self._urgent():
            self._reroute(now, area)

    def _reroute(self, now: int, area: tuple[float, float, float, float]) -> None:
        """Check the routes near the newly blocked `area` against the new map; replan those it blocks, and
        repair them at once (`fast_repair`). Only a route's segments near the area are checked: the rest
        were valid on the map the route was checked against last, and only these cells changed since.
        All the routes' segments go into one exact check, and all blocked routes into one repair: the
        exact tests cost mostly per call, and the last robot of a burst waits for the whole burst."""
        edge = self.edge
        version = edge.fusion.version
        world = edge.fusion.planning_world(edge.radius_m)
        cause = edge.fusion.last_change_cause_ns
        # a route the new cells can block passes within a robot radius of them (a cell of slack)
        reach = edge.radius_m + edge.fusion.resolution_m
        x0, y0, x1, y1 = area[0] - reach, area[1] - reach, area[2] + reach, area[3] + reach
        near_ids: list[str] = []
        starts: list[np.ndarray] = []
        ends: list[np.ndarray] = []
        for rid, plan in edge.plans.items():
            rec = edge.peek(rid)
            if plan.waypoints is None or rec is None or rec.pose is None or plan.goal_reached_ns:
                continue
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
            return
        free = world.segments_free(np.concatenate(starts), np.concatenate(ends))
        per_route = np.split(free, np.cumsum([len(a) for a in starts])[:-1])
        blocked = [rid for rid, ok in zip(near_ids, per_route, strict=True) if not ok.all()]
        for rid in blocked:
            log.info("map v%d blocks the route of %s: replanning", version, rid)
            edge.plans[rid].request(ReplanReason.MAP, cause)
        if blocked and edge.cfg.fast_repair:
            self.repair(blocked, world, now, cause)

    def repair(self, robot_ids: list[str], world: PlanningWorld, now: int, cause_ns: int) -> None:
        """Send the robots whose routes a map change blocked a valid detour at once: the grid optimum on
        the inflated grid (one multi-source search), tautened, and validated (milliseconds, in this
        thread); the planning tick then refines it with `sa`. The tautened paths are validated, not the
        grid paths: a tautened path is made of exactly checked shortcuts and grid segments, so checking
        it covers the grid segments it kept, with far fewer segments. `cause_ns` is the stamp of the
        sighting that made the change: the detour answers it, also when a robot had another request
        pending (a new goal's, whose stamp is older)."""
        edge = self.edge
        todo = []
        for rid in robot_ids:
            plan, rec = edge.plans[rid], edge.peek(rid)
            if plan.goal is None or rec is None or rec.pose is None:
                continue
            start = free_start(world, (rec.pose.x_m, rec.pose.y_m))
            todo.append(
                (rid, plan, (rec.pose.x_m, rec.pose.y_m), PlanProblem(start, (plan.goal.x_m, plan.goal.y_m)))
            )
        if not todo:
            return
        t0 = time.perf_counter()
        found = [
            (item, path)
            for item, path in zip(todo, grid_paths(world, [p for *_, p in todo]), strict=True)
            if path is not None  # else the planning tick will try with `sa` (and say why it fails)
        ]
        paths = tauten_many(world, [path for _, path in found])
        for ((_rid, plan, here, _), _), path, ok in zip(found, paths, world.paths_valid(paths), strict=True):
            if not ok:
                continue
            waypoints = path if np.allclose(path[0], here) else np.vstack([here, path])
            plan.waypoints = waypoints
            plan.route_goal_id = plan.goal.goal_id if plan.goal else ""
            plan.route_map_version = edge.fusion.version
            plan.progress_mark = None
            self.send(plan, waypoints, now, cause_ns, sighting=cause_ns > 0)
            if cause_ns > 0:
                plan.sighting_seqs.add(plan.seq)
            plan.pending, plan.pending_cause_ns = ReplanReason.REFINE, 0
        log.debug("repaired %d route(s) in %.1f ms", len(todo), 1e3 * (time.perf_counter() - t0))

    # ---- the planning tick --------------------------------------------------------------------------
    def check_robots(self, now: int) -> None:
        """Hand the next task's goal to every alive robot that has dwelt at its goal long enough."""
        edge = self.edge
        alive = set(edge.registry.alive_ids())
        for rid, plan in edge.plans.items():
            if (
                edge.cfg.tasks
                and edge.scenario.stations
                and rid in alive
                and plan.goal_reached_ns
                and now - plan.goal_reached_ns >= edge.cfg.routes.goal_dwell_s * 1e9
            ):
                plan.set_goal(edge.tasks.next_goal(rid, now))

    def start(self, now: int) -> None:
        """Hand every ready robot's problem to the planner worker as one batch (one tick in flight)."""
        edge = self.edge
        alive = set(edge.registry.alive_ids())
        ready = []
        for rid, plan in sorted(edge.plans.items()):
            rec = edge.peek(rid)
            if rid in alive and rec is not None and rec.pose is not None and plan.ready(now):
                ready.append((rid, plan, rec.pose))
        if not ready:
            return
        world = edge.fusion.planning_world(edge.radius_m)
        problems = []
        for rid, plan, pose in ready:
            assert plan.goal is not None
            start = free_start(world, (pose.x_m, pose.y_m))
            problems.append(self.problem(rid, start, (plan.goal.x_m, plan.goal.y_m), now))
        self._inflight_ids = [rid for rid, _, _ in ready]
        self._inflight_starts = [(pose.x_m, pose.y_m) for _, _, pose in ready]
        self._inflight_causes = [(plan.pending, plan.pending_cause_ns) for _, plan, _ in ready]
        self._inflight_goals = [plan.goal.goal_id if plan.goal else "" for _, plan, _ in ready]
        for _, plan, _ in ready:
            plan.pending = None
        self._inflight_meta = (edge.fusion.version, now)
        if self.worker is not None:
            self.inflight = self.worker.submit(
                world,
                edge.fusion.version,
                problems,
                max_iterations=edge.cfg.plan_iterations,
                time_budget_s=edge.cfg.plan_time_budget_s,
                seed=edge.cfg.seed,
            )
            return
        budget = PlanBudget(
            max_iterations=edge.cfg.plan_iterations,
            time_budget_s=edge.cfg.plan_time_budget_s,
            give_way=self._give_way,
        )
        self.inflight = self._pool.submit(
            edge.planner.plan, world, problems, budget=budget, seed=edge.cfg.seed
        )

    def problem(
        self, rid: str, start: tuple[float, float], goal: tuple[float, float], now: int
    ) -> PlanProblem:
        """The planning problem of robot `rid`; with separation on, every other live robot enters it as a
        TimedPath (the rest of its current route from where it is, or the spot where it stands)."""
        edge = self.edge
        avoid: list[TimedPath] = []
        if edge.cfg.separation:
            for other in edge.registry.alive_ids():
                rec = edge.peek(other)
                if other == rid or rec is None or rec.pose is None:
                    continue
                here = np.array([rec.pose.x_m, rec.pose.y_m])
                plan = edge.plans.get(other)
                waypoints = here[None, :]
                if plan is not None and plan.waypoints is not None and not plan.goal_reached_ns:
                    rest = plan.rest_of_route(rec.pose.x_m, rec.pose.y_m)
                    waypoints = np.vstack([here, rest]) if len(rest) else waypoints
                radius = edge.radius(rid) + edge.radius(other) + edge.cfg.separation_margin_m
                avoid.append(TimedPath(waypoints, speed_mps=edge.cfg.speed_mps, radius_m=radius))
        return PlanProblem(start=start, goal=goal, avoid=tuple(avoid), speed_mps=edge.cfg.speed_mps)

    def collect(self, now: int) -> None:
        """Take the finished tick's results: send each route that is still for the robot's goal and
        valid on the current map; a failure backs off, a route a newer map blocks is planned again."""
        edge = self.edge
        fut = self.inflight
        if fut is None or not fut.done():
            return
        self.inflight = None
        version, started = self._inflight_meta
        try:
            results = fut.result()
        except Exception:
            log.exception("planning failed")
            results = []
        plan_s = (now - started) / 1e9
        edge.metrics.on_plan(len(self._inflight_ids), plan_s)
        for i, rid in enumerate(self._inflight_ids):
            plan = edge.plans[rid]
            reason, cause = self._inflight_causes[i]
            res = results[i] if i < len(results) else None
            if res is None or not res.ok:
                why = res.failure.value if res is not None else "error"
                log.warning(
                    "no route for %s to goal %s: %s", rid, plan.goal.goal_id if plan.goal else "-", why
                )
                plan.failed(now, edge.cfg.routes)
                continue
            goal_id = self._inflight_goals[i]
            if plan.goal is None or plan.goal.goal_id != goal_id:
                continue  # the goal changed while this was planned: the new one is pending
            start = np.asarray([self._inflight_starts[i]])
            if version != edge.fusion.version:
                # planned on an older map: send it only if it is still valid, else plan again
                current = edge.fusion.planning_world(edge.radius_m)
                if current.first_invalid_segment(res.waypoints) is not None:
                    plan.request(reason or ReplanReason.MAP, cause)
                    continue
            plan.failures = 0
            waypoints = (
                res.waypoints
                if np.allclose(res.waypoints[0], start[0])
                else np.vstack([start, res.waypoints])
            )
            plan.waypoints = waypoints
            plan.route_goal_id = plan.goal.goal_id if plan.goal else ""
            plan.route_map_version = version
            plan.progress_mark = None
            self.send(
                plan, waypoints, now, cause if reason is not None else 0, sighting=reason is ReplanReason.MAP
            )
            if reason is ReplanReason.MAP:
                plan.sighting_seqs.add(plan.seq)
            log.debug(
                "route %d for %s (%s): %.1f m, %d waypoints",
                plan.seq,
                rid,
                reason,
                res.length_m,
                len(waypoints),
            )

    # ---- routes -------------------------------------------------------------------------------------
    def send(
        self, plan: RobotPlan, waypoints: np.ndarray, now: int, cause_ns: int, *, sighting: bool = False
    ) -> None:
        """Publish `waypoints` as `plan`'s next route (the edge's term, the map version, the lease),
        stamped when it is sent (later than `now`, the loop pass's start, by the work done since)."""
        edge = self.edge
        now = max(now, edge.clock_ns())
        msg = plan.route_message(
            waypoints,
            now_ns=now,
            term=edge.term,
            map_version=edge.fusion.version,
            cfg=edge.cfg.routes,
            cause_ns=cause_ns,
        )
        payload = encode(msg)
        edge.transport.put(edge.keys.route(plan.robot_id), payload)
        edge.metrics.on_sent(plan.robot_id, "route", len(payload), now)
        if sighting and cause_ns:
            edge.metrics.on_cause_to_publish(plan.robot_id, now - cause_ns)

    def refresh_routes(self, now: int) -> None:
        """Re-send every current route older than `refresh_s` from the robot's position (the lease)."""
        edge = self.edge
        refresh_ns = edge.cfg.routes.refresh_s * 1e9
        for rid, plan in edge.plans.items():
            rec = edge.peek(rid)
            if plan.waypoints is None or rec is None or rec.pose is None or not rec.alive:
                continue
            if plan.goal_reached_ns or plan.route_goal_id != (plan.goal.goal_id if plan.goal else ""):
                continue
            if now - plan.sent_ns < refresh_ns:
                continue
            rest = plan.rest_of_route(rec.pose.x_m, rec.pose.y_m)
            self.send(plan, rest, now, 0)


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


__all__ = ["Replanner", "free_start"]
