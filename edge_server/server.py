"""The edge server: the fleet registry, map fusion, batched replanning and route leases, wired to a
`Transport`.

One loop thread owns all state: it drains the inboxes the transport fills (never working inside a
network callback), decodes every payload strictly (a bad one is counted by reason and dropped), fuses
sightings, decides who needs a route, and hands each planning tick's requests to one planner worker
thread as a single batch. Results come back to the loop, which publishes the routes and re-sends every
route at `refresh_s`, releasing the next part of it (the lease).
"""

from __future__ import annotations

import concurrent.futures
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from edge_server.fusion import FusedMap, FusionConfig
from edge_server.metrics import EdgeMetrics
from edge_server.planning import PlanBudget, PlanningWorld, PlanProblem, PlanResult, make_planner
from edge_server.planning.anyangle import tauten
from edge_server.planning.separation import TimedPath
from edge_server.registry import FleetRegistry, RobotRecord
from edge_server.routes import ReplanReason, RobotPlan, RouteConfig, remaining_route
from edge_server.tasks import TaskGenerator
from shared.clock import encode_clock_reply
from shared.codec import DecodeError, decode_for_key, encode
from shared.keys import Keys, RobotTopic, parse_key
from shared.maps.scenario import Scenario
from shared.messages import Goal, Pose, Sightings, Status
from shared.transport import Inbox, PresenceEvent, Received, Transport

if TYPE_CHECKING:
    from edge_server.rerun_view import RerunView

log = logging.getLogger(__name__)

_SUBSCRIBED = (RobotTopic.POSE, RobotTopic.SIGHTINGS, RobotTopic.STATUS, RobotTopic.GOAL)


@dataclass(frozen=True)
class EdgeConfig:
    """The edge server's settings (periods in seconds)."""

    fleet: str = "demo"
    edge_id: str = "edge-1"
    planner: str = "sa"
    plan_period_s: float = 0.5  # requests arriving within one period are planned in one batch
    plan_iterations: int = 100
    plan_time_budget_s: float = 1.5
    fusion_period_s: float = 0.05
    fast_repair: bool = True  # a blocked route gets an A* detour at once, refined by the planner later
    map_period_s: float = 2.0  # full map update on the map key
    metrics_period_s: float = 1.0
    log_period_s: float = 10.0
    loop_period_s: float = 0.02
    tasks: bool = True  # hand out pick-up/drop-off goals when robots reach theirs
    separation: bool = True  # other robots' routes enter the energy (time-aware)
    speed_mps: float = 0.5  # robots' nominal speed, for route timing
    separation_margin_m: float = 0.3  # kept between two robots' discs, on top of their radii
    robot_radius_m: float | None = None  # None: the largest radius among the scenario's robots
    routes: RouteConfig = field(default_factory=RouteConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    seed: int = 0


class EdgeServer:
    """Serves one fleet on `transport` for `scenario`. Call `start()` then `stop()`, or `run_for(s)`."""

    def __init__(
        self,
        transport: Transport,
        scenario: Scenario,
        config: EdgeConfig | None = None,
        *,
        view: RerunView | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.cfg = config or EdgeConfig()
        self.transport = transport
        self.scenario = scenario
        self.keys = Keys(self.cfg.fleet)
        self.clock_ns = clock_ns
        self.term = clock_ns() // 1_000_000  # a restarted edge outranks its predecessor's routes
        self.radius_m = self.cfg.robot_radius_m or max((r.radius_m for r in scenario.robots), default=0.25)
        self.fusion = FusedMap(scenario.grid, self.cfg.fusion)
        self.registry = FleetRegistry()
        self.metrics = EdgeMetrics()
        self.tasks = TaskGenerator(scenario.stations, seed=self.cfg.seed, robots=scenario.robots)
        self.plans: dict[str, RobotPlan] = {}
        self.view = view
        self.planner = make_planner(self.cfg.planner)
        self.repair_planner = make_planner("astar")
        self._inbox: Inbox[Received] = Inbox(maxlen=50_000)
        self._presence: Inbox[PresenceEvent] = Inbox(maxlen=10_000)
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="planner")
        self._inflight: concurrent.futures.Future[list[PlanResult]] | None = None
        self._inflight_ids: list[str] = []
        self._inflight_starts: list[tuple[float, float]] = []
        self._inflight_causes: list[tuple[ReplanReason | None, int]] = []
        self._inflight_goals: list[str] = []
        self._inflight_meta: tuple[int, int] = (0, 0)  # (map version, started ns)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._metrics_blob = msgspec.msgpack.encode({})
        self._next: dict[str, int] = {}
        # robot id -> (edge clock − robot clock, ping round trip) as the robot last reported (ns)
        self.clock_offsets: dict[str, tuple[int, int]] = {}
        self._handles = [transport.subscribe(self.keys.all_robots(t), self._inbox) for t in _SUBSCRIBED]
        self._handles.append(transport.watch_presence(self.keys.alive_robots(), self._presence))
        self._handles.append(transport.serve(self.keys.metrics(), self._serve_metrics))
        self._handles.append(transport.serve(self.keys.clock(), self._serve_clock))
        self._handles.append(transport.declare_token(self.keys.alive_edge(self.cfg.edge_id)))
        self._viewed_map_version = -1
        self._map_pub = transport.publisher(self.keys.map(), droppable=True)  # never stall the loop
        log.info("edge %s serving fleet %r (term %d)", self.cfg.edge_id, self.cfg.fleet, self.term)

    # ---- lifecycle --------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="edge-loop", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self._pool.shutdown(wait=True, cancel_futures=True)
        for h in reversed(self._handles):
            h.close()
        self.metrics.log_summary()

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self.step()
            except Exception:  # the edge keeps serving; the cause is in the log
                log.exception("edge loop step failed")
            self._stop.wait(max(0.0, self.cfg.loop_period_s - (time.perf_counter() - t0)))

    def step(self) -> None:
        """One pass of the loop: ingest, fuse, plan, publish."""
        now = self.clock_ns()
        self._ingest(now)
        if self._due("fusion", now, self.cfg.fusion_period_s):
            self._fuse(now)
        self._collect_plans(now)
        self._check_robots(now)
        if self._inflight is None and self._due("plan", now, self.cfg.plan_period_s):
            self._start_plans(now)
        self._refresh_routes(now)
        if self._due("map", now, self.cfg.map_period_s):
            self._map_pub.put(encode(self.fusion.to_map_update(full=True, base_version=None)))
        if self._due("metrics", now, self.cfg.metrics_period_s):
            self._metrics_blob = msgspec.msgpack.encode(self.snapshot(now))
            self._log_view(now)
        if self._due("log", now, self.cfg.log_period_s):
            self.metrics.log_summary()

    def _due(self, what: str, now: int, period_s: float) -> bool:
        if now >= self._next.get(what, 0):
            self._next[what] = now + int(period_s * 1e9)
            return True
        return False

    # ---- input ------------------------------------------------------------------------------------
    def _ingest(self, now: int) -> None:
        for ev in self._presence.drain():
            try:
                parsed = parse_key(ev.key)
            except ValueError:
                self.metrics.on_reject("alive", "bad_key")
                continue
            if parsed.robot_id is None:
                continue
            self.registry.on_presence(parsed.robot_id, ev.alive, ev.received_ns)
            log.info("robot %s %s", parsed.robot_id, "appeared" if ev.alive else "disappeared")
            if ev.alive:
                self._plan_for(parsed.robot_id)
        for sample in self._inbox.drain():
            self._handle(sample, now)

    def _handle(self, sample: Received, now: int) -> None:
        topic = sample.key.rsplit("/", 1)[-1]
        try:
            msg = decode_for_key(sample.key, sample.payload)
        except DecodeError as err:
            self.metrics.on_reject(topic, err.reason, detail=str(err))
            return
        rid = str(getattr(msg, "robot_id", ""))
        self.metrics.on_message(rid, topic, len(sample.payload), sample.received_ns)
        match msg:
            case Pose():
                if self.registry.on_pose(msg, sample.received_ns):
                    # the pose's stamp on the edge's clock: the robot's estimate of the offset corrects it
                    offset_ns = self.clock_offsets.get(rid, (0, -1))[0]
                    self.metrics.on_pose_age(rid, sample.received_ns - (msg.stamp_ns + offset_ns))
                    plan = self._plan_for(rid)
                    plan.check_off_route(msg, self.cfg.routes)
                    plan.check_progress(msg, now, self.cfg.routes)
            case Sightings():
                others = [
                    (rec.pose.x_m, rec.pose.y_m, self._radius(r))
                    for r in self.registry.alive_ids()
                    if r != rid and (rec := self._record(r)) is not None and rec.pose is not None
                ]
                self.fusion.integrate(msg, received_ns=sample.received_ns, ignore_hits_near=others)
                if self.view is not None:
                    self.view.log_sightings(
                        rid, np.asarray(msg.hits, dtype=float).reshape(-1, 2), stamp_ns=now
                    )
            case Status():
                if self.registry.on_status(msg, sample.received_ns):
                    if msg.clock_rtt_ns >= 0:
                        self.clock_offsets[rid] = (msg.clock_offset_ns, msg.clock_rtt_ns)
                    self._on_status(self._plan_for(rid), msg, now)
            case Goal():
                log.info("goal %s for %s from a client: (%.2f, %.2f)", msg.goal_id, rid, msg.x_m, msg.y_m)
                self._plan_for(rid).set_goal(msg)
            case _:
                self.metrics.on_reject(topic, "wrong_type")

    def _on_status(self, plan: RobotPlan, status: Status, now: int) -> None:
        if status.route_seq in plan.sighting_seqs and status.route_latency_ns >= 0:
            plan.sighting_seqs.discard(status.route_seq)
            self.metrics.on_sighting_to_route(plan.robot_id, status.route_latency_ns)
        if plan.on_status(status, now):
            log.info(
                "robot %s reached goal %s (%d so far)", plan.robot_id, status.goal_id, plan.goals_reached
            )

    def _record(self, robot_id: str) -> RobotRecord | None:
        try:
            return self.registry.record(robot_id)
        except KeyError:
            return None

    def _radius(self, robot_id: str) -> float:
        return next((r.radius_m for r in self.scenario.robots if r.robot_id == robot_id), self.radius_m)

    def _plan_for(self, robot_id: str) -> RobotPlan:
        plan = self.plans.get(robot_id)
        if plan is None:
            plan = self.plans[robot_id] = RobotPlan(robot_id, self._radius(robot_id))
            robot = next((r for r in self.scenario.robots if r.robot_id == robot_id), None)
            if self.cfg.tasks and (self.scenario.stations or (robot is not None and robot.goal is not None)):
                plan.set_goal(self.tasks.first_goal(robot or robot_id, self.clock_ns()))
            elif robot is not None and robot.goal is not None:
                plan.set_goal(Goal(robot_id, f"{robot_id}-g0", self.clock_ns(), *robot.goal))
        return plan

    # ---- fusion -----------------------------------------------------------------------------------
    def _fuse(self, now: int) -> None:
        if not self.fusion.update(now):
            return
        version = self.fusion.version
        world = self.fusion.planning_world(self.radius_m)
        cause = self.fusion.last_change_cause_ns
        blocked: list[str] = []
        for rid, plan in self.plans.items():
            rec = self._record(rid)
            if plan.waypoints is None or rec is None or rec.pose is None or plan.goal_reached_ns:
                continue
            rest = remaining_route(plan.waypoints, (rec.pose.x_m, rec.pose.y_m))
            if len(rest) >= 2 and world.first_invalid_segment(rest) is not None:
                log.info("map v%d blocks the route of %s: replanning", version, rid)
                plan.request(ReplanReason.MAP, cause)
                blocked.append(rid)
        if blocked and self.cfg.fast_repair:
            self._repair(blocked, world, now)

    def _repair(self, robot_ids: list[str], world: PlanningWorld, now: int) -> None:
        """Send the robots whose routes a map change blocked a valid detour at once: A* on the inflated
        grid, tautened (milliseconds, in this thread); the planning tick then refines it with `sa`."""
        todo = []
        for rid in robot_ids:
            plan, rec = self.plans[rid], self._record(rid)
            if plan.goal is None or rec is None or rec.pose is None:
                continue
            start = _free_start(world, (rec.pose.x_m, rec.pose.y_m))
            todo.append(
                (rid, plan, (rec.pose.x_m, rec.pose.y_m), PlanProblem(start, (plan.goal.x_m, plan.goal.y_m)))
            )
        if not todo:
            return
        t0 = time.perf_counter()
        results = self.repair_planner.plan(world, [p for *_, p in todo])
        for (_rid, plan, here, _), res in zip(todo, results, strict=True):
            if not res.ok:
                continue  # the planning tick will try with `sa`
            path = tauten(world, res.waypoints)
            waypoints = path if np.allclose(path[0], here) else np.vstack([here, path])
            cause = plan.pending_cause_ns
            plan.waypoints = waypoints
            plan.route_goal_id = plan.goal.goal_id if plan.goal else ""
            plan.route_map_version = self.fusion.version
            plan.progress_mark = None
            self._send(plan, waypoints, now, cause, sighting=True)
            plan.sighting_seqs.add(plan.seq)
            plan.pending, plan.pending_cause_ns = ReplanReason.REFINE, 0
        log.debug("repaired %d route(s) in %.1f ms", len(todo), 1e3 * (time.perf_counter() - t0))

    # ---- planning ---------------------------------------------------------------------------------
    def _check_robots(self, now: int) -> None:
        alive = set(self.registry.alive_ids())
        for rid, plan in self.plans.items():
            if (
                self.cfg.tasks
                and self.scenario.stations
                and rid in alive
                and plan.goal_reached_ns
                and now - plan.goal_reached_ns >= self.cfg.routes.goal_dwell_s * 1e9
            ):
                plan.set_goal(self.tasks.next_goal(rid, now))

    def _start_plans(self, now: int) -> None:
        alive = set(self.registry.alive_ids())
        ready = []
        for rid, plan in sorted(self.plans.items()):
            rec = self._record(rid)
            if rid in alive and rec is not None and rec.pose is not None and plan.ready(now):
                ready.append((rid, plan, rec.pose))
        if not ready:
            return
        world = self.fusion.planning_world(self.radius_m)
        problems = []
        for rid, plan, pose in ready:
            assert plan.goal is not None
            start = _free_start(world, (pose.x_m, pose.y_m))
            problems.append(self._problem(rid, start, (plan.goal.x_m, plan.goal.y_m), now))
        self._inflight_ids = [rid for rid, _, _ in ready]
        self._inflight_starts = [(pose.x_m, pose.y_m) for _, _, pose in ready]
        self._inflight_causes = [(plan.pending, plan.pending_cause_ns) for _, plan, _ in ready]
        self._inflight_goals = [plan.goal.goal_id if plan.goal else "" for _, plan, _ in ready]
        for _, plan, _ in ready:
            plan.pending = None
        self._inflight_meta = (self.fusion.version, now)
        budget = PlanBudget(
            max_iterations=self.cfg.plan_iterations, time_budget_s=self.cfg.plan_time_budget_s
        )
        self._inflight = self._pool.submit(
            self.planner.plan, world, problems, budget=budget, seed=self.cfg.seed
        )

    def _problem(
        self, rid: str, start: tuple[float, float], goal: tuple[float, float], now: int
    ) -> PlanProblem:
        """The planning problem of robot `rid`; with separation on, every other live robot enters it as a
        TimedPath (the rest of its current route from where it is, or the spot where it stands)."""
        avoid: list[TimedPath] = []
        if self.cfg.separation:
            for other in self.registry.alive_ids():
                rec = self._record(other)
                if other == rid or rec is None or rec.pose is None:
                    continue
                here = np.array([rec.pose.x_m, rec.pose.y_m])
                plan = self.plans.get(other)
                waypoints = here[None, :]
                if plan is not None and plan.waypoints is not None and not plan.goal_reached_ns:
                    rest = remaining_route(plan.waypoints, (rec.pose.x_m, rec.pose.y_m))
                    waypoints = np.vstack([here, rest]) if len(rest) else waypoints
                radius = self._radius(rid) + self._radius(other) + self.cfg.separation_margin_m
                avoid.append(TimedPath(waypoints, speed_mps=self.cfg.speed_mps, radius_m=radius))
        return PlanProblem(start=start, goal=goal, avoid=tuple(avoid), speed_mps=self.cfg.speed_mps)

    def _collect_plans(self, now: int) -> None:
        fut = self._inflight
        if fut is None or not fut.done():
            return
        self._inflight = None
        version, started = self._inflight_meta
        try:
            results = fut.result()
        except Exception:
            log.exception("planning failed")
            results = []
        plan_s = (now - started) / 1e9
        self.metrics.on_plan(len(self._inflight_ids), plan_s)
        for i, rid in enumerate(self._inflight_ids):
            plan = self.plans[rid]
            reason, cause = self._inflight_causes[i]
            res = results[i] if i < len(results) else None
            if res is None or not res.ok:
                why = res.failure.value if res is not None else "error"
                log.warning(
                    "no route for %s to goal %s: %s", rid, plan.goal.goal_id if plan.goal else "-", why
                )
                plan.failed(now, self.cfg.routes)
                continue
            goal_id = self._inflight_goals[i]
            if plan.goal is None or plan.goal.goal_id != goal_id:
                continue  # the goal changed while this was planned: the new one is pending
            start = np.asarray([self._inflight_starts[i]])
            if version != self.fusion.version:
                # planned on an older map: send it only if it is still valid, else plan again
                current = self.fusion.planning_world(self.radius_m)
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
            self._send(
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

    def _send(
        self, plan: RobotPlan, waypoints: np.ndarray, now: int, cause_ns: int, *, sighting: bool = False
    ) -> None:
        msg = plan.route_message(
            waypoints,
            now_ns=now,
            term=self.term,
            map_version=self.fusion.version,
            cfg=self.cfg.routes,
            cause_ns=cause_ns,
        )
        payload = encode(msg)
        self.transport.put(self.keys.route(plan.robot_id), payload)
        self.metrics.on_sent(plan.robot_id, "route", len(payload), now)
        if sighting and cause_ns:
            self.metrics.on_cause_to_publish(plan.robot_id, now - cause_ns)

    def _refresh_routes(self, now: int) -> None:
        refresh_ns = self.cfg.routes.refresh_s * 1e9
        for rid, plan in self.plans.items():
            rec = self._record(rid)
            if plan.waypoints is None or rec is None or rec.pose is None or not rec.alive:
                continue
            if plan.goal_reached_ns or plan.route_goal_id != (plan.goal.goal_id if plan.goal else ""):
                continue
            if now - plan.sent_ns < refresh_ns:
                continue
            rest = remaining_route(plan.waypoints, (rec.pose.x_m, rec.pose.y_m))
            self._send(plan, rest, now, 0)

    # ---- output -----------------------------------------------------------------------------------
    def snapshot(self, now: int) -> dict[str, Any]:
        """The metrics snapshot (`EdgeMetrics.snapshot`) plus the fleet and plan state, plain types only;
        "clock" holds each robot's reported {"offset_ns", "rtt_ns"} (edge clock − robot clock)."""
        snap = self.metrics.snapshot(now)
        snap["edge"] = {"edge_id": self.cfg.edge_id, "term": self.term, "map_version": self.fusion.version}
        snap["fleet"] = {
            "alive": sorted(self.registry.alive_ids()),
            "known": sorted(self.registry.known_ids()),
            "discovered_obstacles": len(self.fusion.discovered_obstacles()),
        }
        snap["plans"] = {
            rid: {
                "goal_id": p.goal.goal_id if p.goal else "",
                "goals_reached": p.goals_reached,
                "route_seq": p.seq,
                "route_map_version": p.route_map_version,
                "failures": p.failures,
            }
            for rid, p in sorted(self.plans.items())
        }
        snap["clock"] = {
            rid: {"offset_ns": offset, "rtt_ns": rtt}
            for rid, (offset, rtt) in sorted(self.clock_offsets.items())
        }
        return snap

    def _serve_clock(self, key: str, payload: bytes) -> bytes:
        """A clock ping (shared.clock): when it arrived and when it is answered, on the edge's clock."""
        t1_ns = self.clock_ns()
        return encode_clock_reply(t1_ns, self.clock_ns())

    def _serve_metrics(self, key: str, payload: bytes) -> bytes:
        return self._metrics_blob

    def _log_view(self, now: int) -> None:
        if self.view is None:
            return
        v = self.view
        poses = {}
        for rid in self.registry.alive_ids():
            rec = self._record(rid)
            if rec is not None and rec.pose is not None:
                poses[rid] = (
                    rec.pose.x_m,
                    rec.pose.y_m,
                    rec.pose.heading_rad,
                    self.plans[rid].radius_m if rid in self.plans else self.radius_m,
                )
        if self.fusion.version != self._viewed_map_version:
            self._viewed_map_version = self.fusion.version
            grid = self.scenario.grid
            v.log_map(
                self.fusion.occupancy(),
                origin_xy=(grid.origin_x_m, grid.origin_y_m),
                resolution_m=self.fusion.resolution_m,
                version=self.fusion.version,
                stamp_ns=now,
            )
            v.log_obstacles(self.fusion.discovered_obstacles(), stamp_ns=now)
        v.log_poses(poses, stamp_ns=now)
        v.log_routes(
            {rid: p.waypoints for rid, p in self.plans.items() if p.waypoints is not None}, stamp_ns=now
        )
        snap = self.metrics.snapshot(now)
        figures = {
            "pose_age_p99_s": snap["pose_age_s"]["p99"],
            "plan_time_p50_s": snap["plan_time_s"]["p50"],
            "sighting_to_route_p99_s": snap["sighting_to_route_s"]["robot"]["p99"],
            "uplink_bytes_per_s": snap["total"]["bytes_per_s"],
            "rejected_total": snap["rejected_total"],
        }
        v.log_metrics({k: float(x) for k, x in figures.items() if x is not None}, stamp_ns=now)


def _free_start(world: PlanningWorld, xy: tuple[float, float]) -> tuple[float, float]:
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


__all__ = ["EdgeConfig", "EdgeServer"]
