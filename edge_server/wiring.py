"""The edge's parts and who is given what: each part gets the shared `FleetState` and the few
collaborators it needs, never the server (edge_server.server runs them). Building them does no I/O:
nothing is subscribed, declared or read here."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from edge_server.admission import Guard, MapArea, WireBounds
from edge_server.config import EdgeConfig
from edge_server.deadlock import DeadlockResolver
from edge_server.durable import StateFile, StateKeeper
from edge_server.fleet_state import FleetState, Radii
from edge_server.fusion import FusedMap
from edge_server.ingest import Inboxes, Ingest
from edge_server.intake import SightingIntake, SightingRepair
from edge_server.ledger import SightingLedger
from edge_server.metrics import EdgeMetrics
from edge_server.outputs import EdgeOutputs
from edge_server.parking import SpotDistances
from edge_server.peers import Peers
from edge_server.plan_book import PlanBook
from edge_server.planner_runner import PlannerRunner
from edge_server.registry import FleetRegistry
from edge_server.replanning import Replanner
from edge_server.roles import Roles
from edge_server.schedule import Schedule
from edge_server.sender import RouteSender
from edge_server.tasks import TaskGenerator
from edge_server.trust import EvidenceGate
from shared.bounds import Bounds
from shared.keys import Keys
from shared.maps.scenario import Scenario
from shared.transport import Transport

if TYPE_CHECKING:
    from edge_server.rerun_view import RerunView


@dataclass(frozen=True)
class Basics:
    """What every part may be given: the settings, the fleet's keys, the transport, the scenario, the
    edge's clock and live view, and the shared state with the robots' radii."""

    cfg: EdgeConfig
    keys: Keys
    transport: Transport
    scenario: Scenario
    clock_ns: Callable[[], int]
    view: RerunView | None
    state: FleetState
    radii: Radii
    schedule: Schedule

    @classmethod
    def of(
        cls,
        transport: Transport,
        scenario: Scenario,
        cfg: EdgeConfig,
        clock_ns: Callable[[], int],
        view: RerunView | None,
    ) -> Basics:
        # a restarted edge outranks its predecessor's routes: its term is its start in ms
        state = FleetState(
            FleetRegistry(trust=cfg.trust), term=clock_ns() // 1_000_000, active=not cfg.standby
        )
        radii = Radii.of(scenario.robots, cfg.planning.robot_radius_m)
        return cls(cfg, Keys(cfg.fleet), transport, scenario, clock_ns, view, state, radii, Schedule())

    def wire_bounds(self) -> WireBounds:
        trust = self.cfg.trust
        base = Bounds(
            area_m=self.scenario.grid.extent_m,
            margin_m=trust.margin_m,
            stamp_past_s=trust.stamp_past_s,
            stamp_future_s=trust.stamp_future_s,
        )
        return WireBounds(base, self.state)


@dataclass(frozen=True)
class EdgeParts:
    """The edge's parts, as `build` wires them (edge_server.server says what each stage does)."""

    basics: Basics
    fusion: FusedMap
    metrics: EdgeMetrics
    sightings: SightingLedger
    evidence: EvidenceGate
    tasks: TaskGenerator
    plan_book: PlanBook
    guard: Guard
    bounds_for: WireBounds
    inboxes: Inboxes
    ingest: Ingest
    sighting_repair: SightingRepair
    planner_runner: PlannerRunner
    replanner: Replanner
    sender: RouteSender
    outputs: EdgeOutputs
    roles: Roles
    peers: Peers
    durable: StateKeeper
    deadlocks: DeadlockResolver


def build(b: Basics) -> EdgeParts:
    """Every part of an edge on `b`, wired."""
    cfg, scenario = b.cfg, b.scenario
    fusion = FusedMap(scenario.grid, cfg.fusion)
    metrics = EdgeMetrics()
    sightings = SightingLedger(max_robots=metrics.max_robots, clock=b.clock_ns)  # on the edge's clock
    evidence = EvidenceGate(cfg.trust)
    tasks = TaskGenerator(
        scenario.stations,
        seed=cfg.seed,
        robots=scenario.robots,
        parking=scenario.parking,
        distance=SpotDistances(scenario.grid, scenario.parking) if scenario.parking else None,
    )
    plan_book = PlanBook(
        b.state, robots=scenario.robots, tasks=tasks, tasks_on=cfg.tasks, radii=b.radii, clock_ns=b.clock_ns
    )
    guard, bounds_for, inboxes = Guard(metrics), b.wire_bounds(), Inboxes()
    intake = SightingIntake(
        b.state, evidence=evidence, ledger=sightings, fusion=fusion, rejects=metrics, view=b.view
    )
    ingest = _ingest(b, inboxes, plan_book, evidence, intake, metrics, guard, bounds_for)
    runner = PlannerRunner(cfg.planning, scenario.grid, seed=cfg.seed, lanes=scenario.lanes)
    replanner = Replanner(
        b.state,
        fusion=fusion,
        runner=runner,
        metrics=metrics,
        cfg=cfg.planning,
        routes=cfg.routes,
        radii=b.radii,
        lanes=scenario.lanes,
    )
    sender = _sender(b, metrics, fusion)
    outputs = _outputs(b, metrics, sightings, fusion)
    roles = _roles(b, fusion, runner, plan_book, sender, outputs)
    peers = Peers(
        b.state,
        edge_id=cfg.edge_id,
        fusion=fusion,
        plans=plan_book,
        rejects=metrics,
        guard=guard,
        bounds=bounds_for,
        step_down=roles.step_down,
    )
    durable = _durable(b, fusion, sightings, tasks)
    repair = SightingRepair(sightings, b.transport, b.keys, inboxes.sightings)
    deadlocks = DeadlockResolver(
        b.state, fusion=fusion, radii=b.radii, metrics=metrics, cfg=cfg.deadlock, lanes=scenario.lanes
    )
    return EdgeParts(
        b, fusion, metrics, sightings, evidence, tasks, plan_book, guard, bounds_for, inboxes, ingest, repair,
        runner, replanner, sender, outputs, roles, peers, durable, deadlocks,
    )  # fmt: skip


def _ingest(
    b: Basics,
    inboxes: Inboxes,
    plan_book: PlanBook,
    evidence: EvidenceGate,
    intake: SightingIntake,
    metrics: EdgeMetrics,
    guard: Guard,
    bounds_for: WireBounds,
) -> Ingest:
    return Ingest(
        b.state,
        inboxes,
        plans=plan_book,
        evidence=evidence,
        intake=intake,
        metrics=metrics,
        guard=guard,
        bounds=bounds_for,
        on_map=MapArea(b.scenario.grid),
        radii=b.radii,
        routes=b.cfg.routes,
    )


def _sender(b: Basics, metrics: EdgeMetrics, fusion: FusedMap) -> RouteSender:
    return RouteSender(
        b.state,
        transport=b.transport,
        keys=b.keys,
        metrics=metrics,
        routes=b.cfg.routes,
        map_version=lambda: fusion.version,
        clock_ns=b.clock_ns,
    )


def _outputs(b: Basics, metrics: EdgeMetrics, sightings: SightingLedger, fusion: FusedMap) -> EdgeOutputs:
    return EdgeOutputs(
        b.state,
        edge_id=b.cfg.edge_id,
        metrics=metrics,
        ledger=sightings,
        fusion=fusion,
        grid=b.scenario.grid,
        radii=b.radii,
        fleet_max_age_s=b.cfg.fleet_max_age_s,
        clock_ns=b.clock_ns,
        view=b.view,
    )


def _roles(
    b: Basics,
    fusion: FusedMap,
    runner: PlannerRunner,
    plan_book: PlanBook,
    sender: RouteSender,
    outputs: EdgeOutputs,
) -> Roles:
    return Roles(
        b.state,
        edge_id=b.cfg.edge_id,
        transport=b.transport,
        keys=b.keys,
        serve_metrics=outputs.serve_metrics,
        serve_clock=outputs.serve_clock,
        fusion=fusion,
        fusion_due=lambda now: b.schedule.due("fusion", now, b.cfg.periods.fusion_s),
        runner=runner,
        plans=plan_book,
        sender=sender,
        grace_s=b.cfg.standby_grace_s,
    )


def _durable(b: Basics, fusion: FusedMap, sightings: SightingLedger, tasks: TaskGenerator) -> StateKeeper:
    cfg = b.cfg
    return StateKeeper(
        b.state,
        file=StateFile(cfg.edge_id, cfg.fleet, cfg.state_path, cfg.periods.state_s),
        fusion=fusion,
        ledger=sightings,
        tasks=tasks,
        due=lambda now: b.schedule.due("state", now, cfg.periods.state_s),
        clock_ns=b.clock_ns,
    )


__all__ = ["Basics", "EdgeParts", "build"]
