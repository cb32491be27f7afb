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
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from edge_server.fusion import FusedMap, FusionConfig
from edge_server.metrics import EdgeMetrics
from edge_server.persist import (
    EdgeState,
    PlanState,
    StateFileError,
    adopt_goal,
    export_tasks,
    load_state,
    restore_tasks,
    save_state,
    set_aside,
)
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
from shared.messages import FleetView, Goal, MapUpdate, Pose, Route, Sightings, Status
from shared.transport import Handle, Inbox, PresenceEvent, Received, Transport

if TYPE_CHECKING:
    from edge_server.rerun_view import RerunView

log = logging.getLogger(__name__)

_SUBSCRIBED = (RobotTopic.POSE, RobotTopic.STATUS, RobotTopic.GOAL)
# Sightings are subscribed reliably: robots keep their recent sightings, and this edge gets them as
# history when it (re)starts and again after a link cut (shared.transport, reliable keys); the metrics'
# SightingLedger drops the copies.
_SUBSCRIBED_RELIABLE = (RobotTopic.SIGHTINGS,)


@dataclass(frozen=True)
class EdgeConfig:
    """The edge server's settings (periods in seconds)."""

    fleet: str = "demo"
    edge_id: str = "edge-1"
    planner: str = "sa"
    plan_period_s: float = 0.5  # requests arriving within one period are planned in one batch
    plan_iterations: int = 100
    plan_time_budget_s: float = 1.5
    fusion_period_s: float = 0.01  # fusing is cheap (µs): a sighting reaches the map within a loop pass
    fast_repair: bool = True  # a blocked route gets an A* detour at once, refined by the planner later
    map_period_s: float = 2.0  # full map update on the map key
    fleet_period_s: float = 0.1  # FleetView (robot positions) on the edge/fleet key
    fleet_max_age_s: float = 1.0  # a robot whose last pose is older than this is left out of it
    metrics_period_s: float = 1.0
    log_period_s: float = 10.0
    loop_period_s: float = 0.01
    tasks: bool = True  # hand out pick-up/drop-off goals when robots reach theirs
    separation: bool = True  # other robots' routes enter the energy (time-aware)
    speed_mps: float = 0.5  # robots' nominal speed, for route timing
    separation_margin_m: float = 0.3  # kept between two robots' discs, on top of their radii
    robot_radius_m: float | None = None  # None: the largest radius among the scenario's robots
    routes: RouteConfig = field(default_factory=RouteConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    seed: int = 0
    state_path: Path | None = None  # durable state (edge_server.persist): resumed on start, saved on change
    state_period_s: float = 1.0  # the state is saved at most this often (and on stop)
    standby: bool = False  # start as a standby: follow the active edge, take over when its token goes
    standby_grace_s: float = 1.0  # a standby waits this long after start before it may take over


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
        self._handles += [
            transport.subscribe_reliable(self.keys.all_robots(t), self._inbox) for t in _SUBSCRIBED_RELIABLE
        ]
        self._handles.append(transport.watch_presence(self.keys.alive_robots(), self._presence))
        self._init_state()
        self._init_roles()
        self._viewed_map_version = -1
        self._map_pub = transport.publisher(self.keys.map(), droppable=True)  # never stall the loop
        # robots that may not read each other's poses (secured deployments) see each other through this
        self._fleet_pub = transport.publisher(self.keys.fleet_view(), droppable=True)
        log.info(
            "edge %s %s fleet %r (term %d)",
            self.cfg.edge_id,
            "serving" if self.active else "standing by for",
            self.cfg.fleet,
            self.term,
        )

    # ---- lifecycle --------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="edge-loop", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._close_roles()
        for h in reversed(self._handles):
            h.close()
        self._save_on_stop()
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
        self._ingest_peers(now)
        if not self.active and not self._standby_step(now):
            self._save_if_due(now)
            return
        if self._due("fusion", now, self.cfg.fusion_period_s):
            self._fuse(now)
        self._collect_plans(now)
        self._check_robots(now)
        if self._inflight is None and self._due("plan", now, self.cfg.plan_period_s):
            self._start_plans(now)
        self._refresh_routes(now)
        if self._due("map", now, self.cfg.map_period_s):
            self._map_pub.put(encode(self.fusion.to_map_update(full=True, base_version=None)))
        if self._due("fleet", now, self.cfg.fleet_period_s):
            self._fleet_pub.put(encode(self.fleet_view(now)))
        if self._due("metrics", now, self.cfg.metrics_period_s):
            self._metrics_blob = msgspec.msgpack.encode(self.snapshot(now))
            self._log_view(now)
        if self._due("log", now, self.cfg.log_period_s):
            self.metrics.log_summary()
        self._save_if_due(now)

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
        if len(self.plans) > self.registry.max_records:
            self._forget_evicted()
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
            case Pose() | Sightings() if not self._on_map(*_position(msg)):
                # a robot is on its map: this is garbage (and huge coordinates would overflow grid casts)
                self.metrics.on_reject(topic, "off_map", detail=f"at ({_position(msg)[0]:.6g}, ...)")
            case Pose():
                if self.registry.on_pose(msg, sample.received_ns):
                    # the pose's stamp on the edge's clock: the robot's estimate of the offset corrects it
                    offset_ns = self.clock_offsets.get(rid, (0, -1))[0]
                    self.metrics.on_pose_age(rid, sample.received_ns - (msg.stamp_ns + offset_ns))
                    if (plan := self._plan_if_known(rid)) is not None:
                        plan.check_off_route(msg, self.cfg.routes)
                        plan.check_progress(msg, now, self.cfg.routes)
                elif rid not in self.registry:
                    self.metrics.on_reject(topic, "registry_full", detail=f"robot {rid!r}")
            case Sightings():
                # its age on the edge's clock (the robot's clock offset corrects the stamp)
                age_ns = sample.received_ns - (msg.stamp_ns + self.clock_offsets.get(rid, (0, -1))[0])
                if not self.metrics.sightings.admit(rid, msg.seq, msg.stamp_ns, age_ns=age_ns):
                    return  # a copy: a replayed history, or a robot that sent it twice
                # A late one (recovered after an outage) counts as fresh evidence: its decay starts now.
                others = [
                    (rec.pose.x_m, rec.pose.y_m, self._radius(r))
                    for r in self.registry.alive_ids()
                    if r != rid and (rec := self._record(r)) is not None and rec.pose is not None
                ]
                with np.errstate(invalid="ignore", over="ignore"):  # far-off beam ends: cast, then dropped
                    self.fusion.integrate(msg, received_ns=sample.received_ns, ignore_hits_near=others)
                if self.view is not None:
                    self.view.log_sightings(
                        rid, np.asarray(msg.hits, dtype=float).reshape(-1, 2), stamp_ns=now
                    )
            case Status():
                if self.registry.on_status(msg, sample.received_ns):
                    if msg.clock_rtt_ns >= 0:
                        self.clock_offsets[rid] = (msg.clock_offset_ns, msg.clock_rtt_ns)
                    if (plan := self._plan_if_known(rid)) is not None:
                        self._on_status(plan, msg, now)
                elif rid not in self.registry:
                    self.metrics.on_reject(topic, "registry_full", detail=f"robot {rid!r}")
            case Goal():
                if not self._on_map(msg.x_m, msg.y_m):
                    self.metrics.on_reject(topic, "off_map", detail=f"goal ({msg.x_m:.6g}, {msg.y_m:.6g})")
                    return
                plan = self._plan_if_known(rid, any_record=True)
                if plan is None:
                    self.metrics.on_reject(topic, "unknown_robot", detail=f"robot {rid!r}")
                    return
                log.info("goal %s for %s from a client: (%.2f, %.2f)", msg.goal_id, rid, msg.x_m, msg.y_m)
                plan.set_goal(msg)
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

    def _on_map(self, x_m: float, y_m: float) -> bool:
        grid = self.scenario.grid
        width_m, height_m = grid.size_m
        return 0.0 <= x_m - grid.origin_x_m < width_m and 0.0 <= y_m - grid.origin_y_m < height_m

    def _plan_if_known(self, robot_id: str, *, any_record: bool = False) -> RobotPlan | None:
        """The robot's plan, created for a robot whose token is present or that the scenario lists
        (with `any_record`, also for one the registry holds a pose or status of); None for others, so
        data under made-up ids neither grows `plans` nor claims stations."""
        if robot_id in self.plans or any(r.robot_id == robot_id for r in self.scenario.robots):
            return self._plan_for(robot_id)
        rec = self._record(robot_id)
        if rec is not None and (rec.alive or any_record):
            return self._plan_for(robot_id)
        return None

    def _forget_evicted(self) -> None:
        """Drop the plans and clock offsets of robots the registry evicted (gone, and beyond its bound)."""
        keep = set(self.registry.known_ids()) | {r.robot_id for r in self.scenario.robots}
        for rid in [r for r in self.plans if r not in keep]:
            del self.plans[rid]
            self.tasks.release(rid)
        for rid in [r for r in self.clock_offsets if r not in keep]:
            del self.clock_offsets[rid]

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

    # ---- durable state (edge_server.persist) -----------------------------------------------------
    def _init_state(self) -> None:
        """Resume from `cfg.state_path` when it holds a state; a damaged one is set aside, never loaded."""
        self._saved_signature: tuple[object, ...] | None = None
        self._save_future: concurrent.futures.Future[None] | None = None
        self._writer = (
            concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="state-writer")
            if self.cfg.state_path is not None
            else None
        )
        path = self.cfg.state_path
        if path is None:
            return
        try:
            state = load_state(path)
        except FileNotFoundError:
            log.info("no state file %s yet: starting fresh", path)
            return
        except StateFileError as err:
            log.error("cannot resume: %s; starting fresh, the file is kept as %s", err, set_aside(path))
            return
        except OSError as err:
            log.error("cannot read the state file %s: %s; starting fresh", path, err)
            return
        try:
            self.restore_state(state)
        except ValueError as err:
            log.error(
                "cannot resume from %s: %s; starting fresh, the file is kept as %s",
                path,
                err,
                set_aside(path),
            )
            return
        log.info(
            "resumed from %s: map v%d, %d robot plan(s), saved term %d -> term %d",
            path,
            self.fusion.version,
            len(self.plans),
            state.term,
            self.term,
        )

    def export_state(self, now: int) -> EdgeState:
        """What this edge resumes from after a restart (copies: safe to hand to another thread)."""
        plans = [
            PlanState(
                robot_id=rid,
                radius_m=p.radius_m,
                goal=p.goal,
                waypoints=None if p.waypoints is None else [(float(x), float(y)) for x, y in p.waypoints],
                route_goal_id=p.route_goal_id,
                route_map_version=p.route_map_version,
                seq=p.seq,
                goal_reached_ns=p.goal_reached_ns,
                goals_reached=p.goals_reached,
                pending=None if p.pending is None else p.pending.value,
            )
            for rid, p in sorted(self.plans.items())
        ]
        return EdgeState(
            edge_id=self.cfg.edge_id,
            fleet=self.cfg.fleet,
            term=self.term,
            saved_ns=now,
            fusion=self.fusion.export_state(),
            plans=plans,
            tasks=export_tasks(self.tasks),
        )

    def restore_state(self, state: EdgeState) -> None:
        """Take over `state`: the fused map (same version and discovered obstacles), goals, routes and the
        task generator; the term becomes newer than the saved one, so the routes this edge re-sends from
        each robot's pose outrank the ones it sent before. Raises ValueError (nothing changed) when the
        state is for another fleet or map."""
        if state.fleet != self.cfg.fleet:
            raise ValueError(f"the state is for fleet {state.fleet!r}, this edge serves {self.cfg.fleet!r}")
        plans: dict[str, RobotPlan] = {}
        for ps in state.plans:
            pending = next((r for r in ReplanReason if r.value == ps.pending), None)
            plan = RobotPlan(
                ps.robot_id,
                ps.radius_m,
                goal=ps.goal,
                waypoints=None
                if ps.waypoints is None
                else np.asarray(ps.waypoints, dtype=float).reshape(-1, 2),
                route_goal_id=ps.route_goal_id,
                route_map_version=ps.route_map_version,
                seq=ps.seq,
                goal_reached_ns=ps.goal_reached_ns,
                goals_reached=ps.goals_reached,
                pending=pending,
            )
            if plan.goal is not None and plan.waypoints is None and not plan.goal_reached_ns:
                plan.request(ReplanReason.GOAL)
            plans[ps.robot_id] = plan
        self.fusion.restore_state(state.fusion)  # validates before it changes anything
        self.plans = plans
        restore_tasks(self.tasks, state.tasks)
        self.term = max(self.term, state.term + 1)

    def _state_signature(self) -> tuple[object, ...]:
        """Changes whenever anything saved changes (cheap: no grid copies)."""
        return (
            self.term,
            self.fusion.version,
            self.fusion.scans_integrated,
            tuple(
                (rid, p.seq, p.goal.goal_id if p.goal else "", p.goals_reached, p.goal_reached_ns)
                for rid, p in self.plans.items()
            ),
        )

    def _save_if_due(self, now: int) -> None:
        if self._writer is None or not self._due("state", now, self.cfg.state_period_s):
            return
        if self._save_future is not None and not self._save_future.done():
            return  # the previous write is still going: try again next period
        signature = self._state_signature()
        if signature == self._saved_signature:
            return
        self._saved_signature = signature
        self._save_future = self._writer.submit(self._write_state, self.export_state(now))

    def _write_state(self, state: EdgeState) -> None:
        assert self.cfg.state_path is not None
        try:
            save_state(self.cfg.state_path, state)
        except OSError as err:  # the edge keeps serving; the previous file is intact
            log.error("cannot save the state to %s: %s", self.cfg.state_path, err)
            self._saved_signature = None

    def _save_on_stop(self) -> None:
        if self._writer is None:
            return
        self._writer.shutdown(wait=True)
        self._write_state(self.export_state(self.clock_ns()))

    # ---- roles: active and standby -----------------------------------------------------------------
    # An active edge serves: it plans, publishes routes, the map and the fleet view, answers the metrics
    # and clock queries and holds the token alive/edge/<id>. A standby holds no token, serves and
    # publishes nothing, and follows: it fuses the robots' sightings and takes in their poses and status
    # like the active edge, adopts the active edge's full map updates (FusedMap.follow) and keeps the
    # routes it sends as its own plans (with their term and seq). When no other edge's token is alive
    # (and `standby_grace_s` has passed since it started) it takes over in that loop pass: a term above
    # every term it has seen, and every robot's route re-sent from the robot's pose.
    # Split brain (two active edges: a partition healed, a frozen edge resumed, an old primary restarted
    # beside the standby that replaced it): the higher term wins. Robots accept only newer (term, seq),
    # and an active edge that receives a route with a term above its own while another edge's token is
    # alive steps down to standby. Edge ids must differ; two standbys taking over in the same millisecond
    # would share a term (not handled: run one standby).
    def _init_roles(self) -> None:
        self.active = not self.cfg.standby
        self.edges_alive: set[str] = set()  # other edges' ids whose alive/edge token is up
        self._highest_term = 0  # the highest term seen in another edge's routes
        self._followed: dict[str, tuple[int, int]] = {}  # robot -> (term, seq) of the last route followed
        self._standby_since_ns = self.clock_ns()
        self._role_handles: list[Handle] = []
        self._edge_presence: Inbox[PresenceEvent] = Inbox(maxlen=1_000)
        self._peer_inbox: Inbox[Received] = Inbox(maxlen=10_000)
        t = self.transport
        self._handles.append(t.watch_presence(self.keys.alive_edges(), self._edge_presence))
        self._handles.append(t.subscribe(self.keys.all_robots(RobotTopic.ROUTE), self._peer_inbox))
        self._handles.append(t.subscribe(self.keys.map(), self._peer_inbox))
        if self.active:
            self._declare_active()

    def _declare_active(self) -> None:
        t = self.transport
        self._role_handles = [
            t.serve(self.keys.metrics(), self._serve_metrics),
            t.serve(self.keys.clock(), self._serve_clock),
            t.declare_token(self.keys.alive_edge(self.cfg.edge_id)),
        ]

    def _close_roles(self) -> None:
        for h in reversed(self._role_handles):
            h.close()
        self._role_handles = []

    def _ingest_peers(self, now: int) -> None:
        """Other edges: their tokens, the routes on the route keys and the full map updates."""
        for ev in self._edge_presence.drain():
            try:
                edge_id = parse_key(ev.key).edge_id
            except ValueError:
                self.metrics.on_reject("alive", "bad_key")
                continue
            if edge_id is None or edge_id == self.cfg.edge_id:
                continue
            if ev.alive and edge_id not in self.edges_alive:
                self.edges_alive.add(edge_id)
                log.info("edge %s appeared", edge_id)
            elif not ev.alive and edge_id in self.edges_alive:
                self.edges_alive.discard(edge_id)
                log.warning("edge %s disappeared", edge_id)
        for sample in self._peer_inbox.drain():
            try:
                msg = decode_for_key(sample.key, sample.payload)
            except DecodeError as err:
                self.metrics.on_reject(sample.key.rsplit("/", 1)[-1], err.reason, detail=str(err))
                continue
            match msg:
                case Route():
                    self._on_peer_route(msg, now)
                case MapUpdate() if not self.active and msg.full:
                    try:
                        self.fusion.follow(msg)
                    except ValueError as err:
                        self.metrics.on_reject("map", "geometry", detail=str(err))
                case _:
                    pass

    def _on_peer_route(self, route: Route, now: int) -> None:
        if self.active and route.term == self.term:
            return  # our own route, back from the bus
        self._highest_term = max(self._highest_term, route.term)
        if self.active:
            if route.term > self.term and self.edges_alive:
                self._step_down(route.term, now)
            else:
                return
        order = (route.term, route.seq)
        if order <= self._followed.get(route.robot_id, (-1, -1)):
            return
        self._followed[route.robot_id] = order
        plan = self._plan_for(route.robot_id)
        plan.waypoints = np.asarray(route.waypoints, dtype=float).reshape(-1, 2)
        plan.seq = route.seq
        plan.sent_ns = now
        plan.route_goal_id = route.goal_id
        plan.route_map_version = route.map_version
        if plan.goal is None or plan.goal.goal_id != route.goal_id:
            # the active edge's goal travels only as its route's end
            x_m, y_m = route.waypoints[-1]
            plan.goal = Goal(route.robot_id, route.goal_id, route.stamp_ns, x_m, y_m)
            plan.goal_reached_ns = 0
        plan.pending, plan.pending_cause_ns = None, 0
        plan.failures, plan.retry_after_ns = 0, 0

    def _step_down(self, their_term: int, now: int) -> None:
        log.warning(
            "edge %s: routes with term %d > own term %d while edge(s) %s are alive: stepping down to standby",
            self.cfg.edge_id,
            their_term,
            self.term,
            ", ".join(sorted(self.edges_alive)),
        )
        self.active = False
        self._close_roles()
        self._inflight = None  # its result, if it comes, is ignored
        self._standby_since_ns = now

    def _standby_step(self, now: int) -> bool:
        """A standby's loop pass after ingesting: keep the fused map current; take over when no other
        edge is alive. Returns whether it took over (then the pass goes on as an active edge's)."""
        if self._due("fusion", now, self.cfg.fusion_period_s):
            self.fusion.update(now)
        if self.edges_alive or now - self._standby_since_ns < self.cfg.standby_grace_s * 1e9:
            return False
        self.take_over(now)
        return True

    def take_over(self, now: int) -> None:
        """Become the active edge: a new term above every term seen, the role's handles, and every
        robot's followed route re-sent at once from where the robot is."""
        self.term = max(now // 1_000_000, self._highest_term + 1, self.term + 1)
        self.active = True
        self._declare_active()
        log.warning("edge %s takes over the fleet (term %d)", self.cfg.edge_id, self.term)
        sent = 0
        for rid, plan in sorted(self.plans.items()):
            if plan.goal is not None:
                adopt_goal(self.tasks, plan.goal)
            rec = self._record(rid)
            if plan.waypoints is None or rec is None or rec.pose is None or not rec.alive:
                continue
            if plan.goal_reached_ns or plan.route_goal_id != (plan.goal.goal_id if plan.goal else ""):
                continue
            self._send(plan, remaining_route(plan.waypoints, (rec.pose.x_m, rec.pose.y_m)), now, 0)
            sent += 1
        log.info("edge %s re-sent %d route(s) with term %d", self.cfg.edge_id, sent, self.term)

    # ---- output -----------------------------------------------------------------------------------
    def snapshot(self, now: int) -> dict[str, Any]:
        """The metrics snapshot (`EdgeMetrics.snapshot`) plus the fleet and plan state, plain types only;
        "clock" holds each robot's reported {"offset_ns", "rtt_ns"} (edge clock − robot clock);
        "sightings_duplicate" counts sightings refused as copies, "sightings_recovered" those taken late
        (replayed after an outage), and "sightings" is the per-robot `SightingLedger.snapshot`."""
        snap = self.metrics.snapshot(now)
        snap["edge"] = {
            "edge_id": self.cfg.edge_id,
            "term": self.term,
            "map_version": self.fusion.version,
            "role": "active" if self.active else "standby",
            "edges_alive": sorted(self.edges_alive),
        }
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
        snap["sightings_duplicate"] = self.metrics.sightings.duplicate
        snap["sightings_recovered"] = self.metrics.sightings.recovered
        snap["sightings"] = self.metrics.sightings.snapshot()
        return snap

    def fleet_view(self, now: int) -> FleetView:
        """The alive robots' latest positions and radii; robots without a pose received in the last
        `fleet_max_age_s` are left out (their position is no longer known)."""
        max_age_ns = int(self.cfg.fleet_max_age_s * 1e9)
        robots = []
        for rid in sorted(self.registry.alive_ids()):
            rec = self._record(rid)
            if rec is None or rec.pose is None or rec.pose_received_ns is None:
                continue
            if now - rec.pose_received_ns > max_age_ns:
                continue
            p = rec.pose
            robots.append((rid, p.x_m, p.y_m, p.heading_rad, self._radius(rid)))
        return FleetView(stamp_ns=now, robots=robots)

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


def _position(msg: Pose | Sightings) -> tuple[float, float]:
    """Where a pose puts its robot, or where a scan was taken from (metres, map frame)."""
    return (msg.x_m, msg.y_m) if isinstance(msg, Pose) else (msg.origin_x_m, msg.origin_y_m)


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
