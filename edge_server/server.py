"""The edge server: the fleet registry, map fusion, batched replanning and route leases, wired to a
`Transport`; this module holds its configuration, lifecycle, loop and input handling.

One loop thread owns all state: it drains the inboxes the transport fills (never working inside a
network callback), decodes every payload strictly (a bad one is counted by reason and dropped), fuses
sightings, decides who needs a route, and hands each planning tick's requests to one planner worker
thread as a single batch. Results come back to the loop, which publishes the routes and re-sends every
route at `refresh_s`, releasing the next part of it (the lease). The loop's parts live beside it:
`replanning` (planning ticks, repair, routes), `roles` (active and standby), `durable` (saved state)
and `outputs` (metrics, clock, fleet view, Rerun view).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from edge_server import durable
from edge_server.durable import StateKeeper
from edge_server.fusion import FusedMap, FusionConfig
from edge_server.metrics import EdgeMetrics
from edge_server.outputs import EdgeOutputs
from edge_server.persist import EdgeState
from edge_server.planning import PlanResult, make_planner
from edge_server.registry import FleetRegistry, RobotRecord
from edge_server.replanning import Replanner
from edge_server.roles import Roles
from edge_server.routes import RobotPlan, RouteConfig
from edge_server.tasks import TaskGenerator
from edge_server.trust import EvidenceGate, Held, TrustConfig
from shared.bounds import Bounds
from shared.codec import DecodeError, decode_for_key, encode, key_robot_id
from shared.keys import Keys, RobotTopic, parse_key
from shared.maps.scenario import Scenario
from shared.messages import FleetView, Goal, Pose, Sightings, Status
from shared.transport import Handle, Inbox, PresenceEvent, Received, Transport

if TYPE_CHECKING:
    import concurrent.futures

    from edge_server.rerun_view import RerunView

log = logging.getLogger(__name__)

_SUBSCRIBED = (RobotTopic.POSE, RobotTopic.STATUS, RobotTopic.GOAL)
# Sightings are subscribed reliably: robots keep their recent sightings, and this edge gets them as
# history when it (re)starts and again after a link cut (shared.transport, reliable keys); the metrics'
# SightingLedger drops the copies.
_SUBSCRIBED_RELIABLE = (RobotTopic.SIGHTINGS,)
_ON_ROBOT_CLOCK = frozenset({RobotTopic.POSE, RobotTopic.SIGHTINGS, RobotTopic.STATUS})  # what robots stamp


@dataclass(frozen=True)
class EdgeConfig:
    """The edge server's settings (periods in seconds)."""

    fleet: str = "demo"
    edge_id: str = "edge-1"
    planner: str = "sa"
    planner_process: bool = False  # plan in a child process (edge_server.planner_worker), not a thread
    planner_nice: int = 10  # ... which lowers its CPU priority by this much (0: as the loop's)
    planner_threads: int = 0  # torch threads of that process (0: torch's default)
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
    repair_period_s: float = 0.25  # how often the sightings ledger's gaps are looked at (edge_server.ledger)
    # what a message must be to count: seqs, evidence, bounds (edge_server.trust)
    trust: TrustConfig = field(default_factory=TrustConfig)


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
        self._scenario_radius_m = {r.robot_id: r.radius_m for r in scenario.robots}
        self.fusion = FusedMap(scenario.grid, self.cfg.fusion)
        self.registry = FleetRegistry(trust=self.cfg.trust)
        self.evidence = EvidenceGate(self.cfg.trust)
        self._bounds = Bounds(
            area_m=scenario.grid.extent_m,
            margin_m=self.cfg.trust.margin_m,
            stamp_past_s=self.cfg.trust.stamp_past_s,
            stamp_future_s=self.cfg.trust.stamp_future_s,
        )
        self.metrics = EdgeMetrics(clock_ns=clock_ns)  # the sightings ledger on the edge's clock too
        self.tasks = TaskGenerator(scenario.stations, seed=self.cfg.seed, robots=scenario.robots)
        self.plans: dict[str, RobotPlan] = {}
        self.view = view
        self.planner = make_planner(self.cfg.planner)
        self._inbox: Inbox[Received] = Inbox(maxlen=50_000)
        # sightings wake the loop at once (a pass between two periods): the path from a sighting to a
        # rerouted robot does not wait out the loop's period; the rest is drained once per pass
        self._wake = threading.Event()
        self._sightings: Inbox[Received] = _WakingInbox(self._wake, maxlen=50_000)
        self._presence: Inbox[PresenceEvent] = Inbox(maxlen=10_000)
        self.replanner = Replanner(self)
        self.outputs = EdgeOutputs(self)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._next: dict[str, int] = {}
        self._handler_errors = 0  # messages whose handling raised (counted "handler_error", logged)
        # robot id -> (edge clock − robot clock, ping round trip) as the robot last reported (ns)
        self.clock_offsets: dict[str, tuple[int, int]] = {}
        self._handles: list[Handle] = [
            transport.subscribe(self.keys.all_robots(t), self._inbox) for t in _SUBSCRIBED
        ]
        self._handles += [
            transport.subscribe_reliable(self.keys.all_robots(t), self._sightings)
            for t in _SUBSCRIBED_RELIABLE
        ]
        self._handles.append(transport.watch_presence(self.keys.alive_robots(), self._presence))
        self.durable = StateKeeper(self)
        self.durable.resume()
        self.active = not self.cfg.standby
        self.edges_alive: set[str] = set()  # other edges' ids whose alive/edge token is up
        self.roles = Roles(self)
        self._handles += self.roles.handles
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

    @property
    def _inflight(self) -> concurrent.futures.Future[list[PlanResult]] | None:
        """The planning tick in flight (`Replanner.inflight`)."""
        return self.replanner.inflight

    @property
    def _role_handles(self) -> list[Handle]:
        """The active role's queryables and token (`Roles.role_handles`); empty while standing by."""
        return self.roles.role_handles

    # ---- lifecycle --------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="edge-loop", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.replanner.shutdown()
        self.roles.close()
        for h in reversed(self._handles):
            h.close()
        self.durable.save_on_stop()
        self.metrics.log_summary()

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.perf_counter()
            self._wake.clear()  # before the pass: a sighting that arrives during it wakes the next one
            try:
                self.step()
            except Exception:  # the edge keeps serving; the cause is in the log
                log.exception("edge loop step failed")
            self._wake.wait(max(0.0, self.cfg.loop_period_s - (time.perf_counter() - t0)))

    def step(self) -> None:
        """One pass of the loop: ingest, fuse, plan, publish."""
        now = self.clock_ns()
        self._ingest(now)
        if self.due("repair", now, self.cfg.repair_period_s):
            self.repair_sightings(now)
        self.roles.ingest_peers(now)
        if not self.active and not self.roles.standby_step(now):
            self.durable.save_if_due(now)
            return
        if self.due("fusion", now, self.cfg.fusion_period_s):
            self.replanner.on_fusion(now)
        self.replanner.collect(now)
        self.replanner.check_robots(now)
        if self.replanner.inflight is None and self.due("plan", now, self.cfg.plan_period_s):
            self.replanner.start(now)
        self.replanner.refresh_routes(now)
        if self.due("map", now, self.cfg.map_period_s):
            self._map_pub.put(encode(self.fusion.to_map_update(full=True, base_version=None)))
        if self.due("fleet", now, self.cfg.fleet_period_s):
            self._fleet_pub.put(encode(self.fleet_view(now)))
        if self.due("metrics", now, self.cfg.metrics_period_s):
            self.outputs.refresh_metrics(now)
        if self.due("log", now, self.cfg.log_period_s):
            self.metrics.log_summary()
        self.durable.save_if_due(now)

    def due(self, what: str, now: int, period_s: float) -> bool:
        """Whether the periodic task `what` is due at `now` (ns); if so, it is next due `period_s` on."""
        if now >= self._next.get(what, 0):
            self._next[what] = now + int(period_s * 1e9)
            return True
        return False

    # ---- the public faces of the parts -------------------------------------------------------------
    def snapshot(self, now: int) -> dict[str, Any]:
        """The metrics snapshot with the fleet and plan state (`EdgeOutputs.snapshot`)."""
        return self.outputs.snapshot(now)

    def fleet_view(self, now: int) -> FleetView:
        """The alive robots' recent positions and radii (`EdgeOutputs.fleet_view`)."""
        return self.outputs.fleet_view(now)

    def export_state(self, now: int) -> EdgeState:
        """What this edge resumes from after a restart (copies: safe to hand to another thread)."""
        return durable.export_state(self, now)

    def restore_state(self, state: EdgeState) -> None:
        """Take over `state`: the fused map (same version and discovered obstacles), goals, routes and the
        task generator; the term becomes newer than the saved one, so the routes this edge re-sends from
        each robot's pose outrank the ones it sent before. Raises ValueError (nothing changed) when the
        state is for another fleet or map."""
        durable.restore_state(self, state)

    def take_over(self, now: int) -> None:
        """Become the active edge: a new term above every term seen, the role's handles, and every
        robot's followed route re-sent at once from where the robot is (`Roles.take_over`)."""
        self.roles.take_over(now)

    def repair_sightings(self, now: int) -> None:
        """Ask the robots' caches again for the sightings the ledger still misses (edge_server.ledger:
        zenoh-ext's subscriber can drop older samples it gets after a newer one); they come back into
        the sightings inbox, and the ledger takes each once."""
        for rid, newest in self.metrics.sightings.repairs_due(now):
            log.info("%s: asking its cache for its last %d sightings (some are missing)", rid, newest)
            try:
                self.transport.fetch_history(self.keys.sightings(rid), self._sightings, newest=newest)
            except Exception as err:  # a closing session: counted as a try; a later gap tries again
                log.warning("%s: cannot ask its cache for its sightings: %s", rid, err)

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
            self.evidence.forget(parsed.robot_id)
            log.info("robot %s %s", parsed.robot_id, "appeared" if ev.alive else "disappeared")
            if ev.alive:
                self.plan_for(parsed.robot_id)
        if len(self.plans) > self.registry.max_records:
            self._forget_evicted()
        for sample in self._inbox.drain():
            self._handle(sample, now)
        held = self.evidence.release()  # sightings that waited for their robot's token or first pose
        sightings = self._sightings.drain()  # after the poses: the robots' latest positions are known
        if sightings or held:
            robots = [(r, x, y, self.radius(r)) for r, x, y in self.registry.alive_positions()]
            for h in held:
                self.guarded("sightings", self._on_sightings, h, now, robots)
            for sample in sightings:
                self._handle(sample, now, robots=robots)

    def guarded(self, topic: str, handler: Callable[..., None], *args: Any) -> None:
        """Run `handler(*args)` for one message: an exception in it is counted ("handler_error") and
        logged, and the loop goes on with the next message."""
        try:
            handler(*args)
        except Exception as err:  # one bad message, or a bug it hits, never stops the edge
            self.metrics.on_reject(topic, "handler_error", detail=f"{type(err).__name__}: {err}")
            self._handler_errors += 1
            if self._handler_errors <= 3:  # the first few with their traceback; the count goes on
                log.exception("handling a %s message failed (%d so far)", topic, self._handler_errors)

    def _handle(
        self, sample: Received, now: int, *, robots: Sequence[tuple[str, float, float, float]] = ()
    ) -> None:
        """Take one received sample (`guarded`); `robots`: (robot_id, x_m, y_m, radius_m) of the alive
        robots as of this pass's poses, which a sighting's hits near them are not evidence of."""
        topic = sample.key.rsplit("/", 1)[-1]
        self.guarded(topic, self._take, sample, topic, now, robots)

    def bounds_for(self, key: str, now_ns: int) -> Bounds:
        """What a payload on `key` taken at `now_ns` (the edge's clock) must be: on the map (plus the
        margin), and stamped near that clock after its robot's clock offset."""
        try:
            rid = key_robot_id(key)
        except DecodeError:
            rid = None  # decoding the key fails again, and names why
        offset_ns = 0  # goals come from clients, routes and maps from edges: on their own clocks
        if rid is not None and key.rsplit("/", 1)[-1] in _ON_ROBOT_CLOCK:
            offset_ns = self.clock_offsets.get(rid, (0, -1))[0]
        return replace(self._bounds, now_ns=now_ns, clock_offset_ns=offset_ns)

    def _take(
        self, sample: Received, topic: str, now: int, robots: Sequence[tuple[str, float, float, float]]
    ) -> None:
        try:
            msg = decode_for_key(sample.key, sample.payload, bounds=self.bounds_for(sample.key, now))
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
                if verdict := self.registry.on_pose(msg, sample.received_ns, now_ns=now):
                    self.evidence.on_pose(msg)
                    # the pose's stamp on the edge's clock: the robot's estimate of the offset corrects it
                    offset_ns = self.clock_offsets.get(rid, (0, -1))[0]
                    self.metrics.on_pose_age(rid, sample.received_ns - (msg.stamp_ns + offset_ns))
                    if (plan := self.plan_if_known(rid)) is not None:
                        plan.check_off_route(msg, self.cfg.routes)
                        plan.check_progress(msg, now, self.cfg.routes)
                else:
                    self.metrics.on_reject(topic, str(verdict.refusal), detail=f"robot {rid!r} seq {msg.seq}")
            case Sightings():
                self._on_sightings(Held(msg, sample.received_ns, now), now, robots)
            case Status():
                if verdict := self.registry.on_status(msg, sample.received_ns, now_ns=now):
                    if msg.clock_rtt_ns >= 0:
                        self.clock_offsets[rid] = (msg.clock_offset_ns, msg.clock_rtt_ns)
                    if (plan := self.plan_if_known(rid)) is not None:
                        self._on_status(plan, msg, now)
                else:
                    self.metrics.on_reject(topic, str(verdict.refusal), detail=f"robot {rid!r} seq {msg.seq}")
            case Goal():
                if not self._on_map(msg.x_m, msg.y_m):
                    self.metrics.on_reject(topic, "off_map", detail=f"goal ({msg.x_m:.6g}, {msg.y_m:.6g})")
                    return
                plan = self.plan_if_known(rid, any_record=True)
                if plan is None:
                    self.metrics.on_reject(topic, "unknown_robot", detail=f"robot {rid!r}")
                    return
                log.info("goal %s for %s from a client: (%.2f, %.2f)", msg.goal_id, rid, msg.x_m, msg.y_m)
                plan.set_goal(msg)
            case _:
                self.metrics.on_reject(topic, "wrong_type")

    def _on_sightings(self, held: Held, now: int, robots: Sequence[tuple[str, float, float, float]]) -> None:
        """Fuse one sighting if the evidence gate lets it count and the ledger has not taken it yet; one
        whose robot's token or first pose has not come waits (`EvidenceGate.hold`)."""
        msg, rid = held.sightings, held.sightings.robot_id
        rec = self.registry.peek(rid)
        why = self.evidence.check(msg, present=rec is not None and rec.alive, now_ns=now)
        if why is not None:
            if self.evidence.waits(why, held, now):
                pushed = self.evidence.hold(replace(held, why=why))
                if pushed is not None:
                    self.metrics.on_reject(
                        "sightings", pushed.why, detail=f"robot {pushed.sightings.robot_id!r}"
                    )
                return
            self.metrics.on_reject("sightings", why, detail=f"robot {rid!r} seq {msg.seq}")
            return
        # its age on the edge's clock (the robot's clock offset corrects the stamp)
        age_ns = held.received_ns - (msg.stamp_ns + self.clock_offsets.get(rid, (0, -1))[0])
        if not self.metrics.sightings.admit(rid, msg.seq, msg.stamp_ns, age_ns=age_ns, run_ns=msg.run_ns):
            return  # a copy: a replayed history, or a robot that sent it twice
        self.evidence.took(rid)
        # A late one (recovered after an outage) counts as fresh evidence: its decay starts now.
        others = [(x, y, r_m) for r, x, y, r_m in robots if r != rid]
        with np.errstate(invalid="ignore", over="ignore"):  # far-off beam ends: cast, then dropped
            self.fusion.integrate(msg, received_ns=held.received_ns, ignore_hits_near=others)
        if self.view is not None:
            self.view.log_sightings(rid, np.asarray(msg.hits, dtype=float).reshape(-1, 2), stamp_ns=now)

    def _on_status(self, plan: RobotPlan, status: Status, now: int) -> None:
        if status.route_seq in plan.sighting_seqs and status.route_latency_ns >= 0:
            plan.sighting_seqs.discard(status.route_seq)
            self.metrics.on_sighting_to_route(plan.robot_id, status.route_latency_ns)
        if plan.on_status(status, now):
            log.info(
                "robot %s reached goal %s (%d so far)", plan.robot_id, status.goal_id, plan.goals_reached
            )

    def record(self, robot_id: str) -> RobotRecord | None:
        """The registry's record of `robot_id`, or None for a robot it does not hold."""
        try:
            return self.registry.record(robot_id)
        except KeyError:
            return None

    def peek(self, robot_id: str) -> RobotRecord | None:
        """The registry's record of `robot_id` itself, not a copy (`FleetRegistry.peek`): read only."""
        return self.registry.peek(robot_id)

    def radius(self, robot_id: str) -> float:
        """The robot's radius (m): the scenario's, else `radius_m`."""
        return self._scenario_radius_m.get(robot_id, self.radius_m)

    def _on_map(self, x_m: float, y_m: float) -> bool:
        grid = self.scenario.grid
        width_m, height_m = grid.size_m
        return 0.0 <= x_m - grid.origin_x_m < width_m and 0.0 <= y_m - grid.origin_y_m < height_m

    def plan_if_known(self, robot_id: str, *, any_record: bool = False) -> RobotPlan | None:
        """The robot's plan, created for a robot whose token is present or that the scenario lists
        (with `any_record`, also for one the registry holds a pose or status of); None for others, so
        data under made-up ids neither grows `plans` nor claims stations."""
        if robot_id in self.plans or any(r.robot_id == robot_id for r in self.scenario.robots):
            return self.plan_for(robot_id)
        rec = self.record(robot_id)
        if rec is not None and (rec.alive or any_record):
            return self.plan_for(robot_id)
        return None

    def _forget_evicted(self) -> None:
        """Drop the plans and clock offsets of robots the registry evicted (gone, and beyond its bound)."""
        keep = set(self.registry.known_ids()) | {r.robot_id for r in self.scenario.robots}
        for rid in [r for r in self.plans if r not in keep]:
            del self.plans[rid]
            self.tasks.release(rid)
        for rid in [r for r in self.clock_offsets if r not in keep]:
            del self.clock_offsets[rid]
        for rid in [r for r in self.evidence.robots() if r not in keep]:
            self.evidence.forget(rid, rate=True)

    def plan_for(self, robot_id: str) -> RobotPlan:
        """The robot's plan, created (with its first goal) if it has none."""
        plan = self.plans.get(robot_id)
        if plan is None:
            plan = self.plans[robot_id] = RobotPlan(robot_id, self.radius(robot_id))
            robot = next((r for r in self.scenario.robots if r.robot_id == robot_id), None)
            if self.cfg.tasks and (self.scenario.stations or (robot is not None and robot.goal is not None)):
                plan.set_goal(self.tasks.first_goal(robot or robot_id, self.clock_ns()))
            elif robot is not None and robot.goal is not None:
                plan.set_goal(Goal(robot_id, f"{robot_id}-g0", self.clock_ns(), *robot.goal))
        return plan


class _WakingInbox(Inbox[Received]):
    """An `Inbox` that sets `wake` on every push."""

    def __init__(self, wake: threading.Event, maxlen: int) -> None:
        super().__init__(maxlen=maxlen)
        self._wake = wake

    def push(self, item: Received) -> None:
        super().push(item)
        self._wake.set()


def _position(msg: Pose | Sightings) -> tuple[float, float]:
    """Where a pose puts its robot, or where a scan was taken from (metres, map frame)."""
    return (msg.x_m, msg.y_m) if isinstance(msg, Pose) else (msg.origin_x_m, msg.origin_y_m)


__all__ = ["EdgeConfig", "EdgeServer"]
