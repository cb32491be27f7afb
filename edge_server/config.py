"""The edge server's settings, grouped by the part of the loop that reads them: how routes are planned
(`PlanningConfig`), how often the loop does each periodic task (`LoopPeriods`), and the rest at the top
of `EdgeConfig` (the fleet, this edge's id and role, tasks, the state file); routes, fusion and the trust
checks keep their own configs (edge_server.routes, .fusion, .trust). Periods are in seconds."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from edge_server.deadlock import DeadlockConfig
from edge_server.fusion import FusionConfig
from edge_server.routes import RouteConfig
from edge_server.trust import TrustConfig


@dataclass(frozen=True)
class PlanningConfig:
    """How the edge plans routes: which planner, where it runs, how long a tick may take, and what a
    problem holds (the other robots' routes, with separation)."""

    planner: str = "tiered"  # the exact shortest path; sa where it comes too close to another robot in time
    process: bool = False  # plan in a child process (edge_server.planner_worker), not a thread
    nice: int = 10  # ... which lowers its CPU priority by this much (0: as the loop's)
    threads: int = 0  # torch threads of that process (0: torch's default)
    period_s: float = 0.5  # requests arriving within one period are planned in one batch
    iterations: int = 100
    time_budget_s: float = 1.5
    fast_repair: bool = True  # a blocked route gets an A* detour at once, refined by the planner later
    local_repair: bool = True  # ... round the changed area onto the rest of its route where one is near
    fast_goals: bool = True  # a new goal gets a route at once (the same planner), refined later
    goals_budget_s: float = 0.015  # ... as many in one loop pass as fit in this (at least two)
    separation: bool = True  # other robots' routes enter the energy (time-aware)
    speed_mps: float = 0.5  # robots' nominal speed, for route timing
    separation_margin_m: float = 0.3  # kept between two robots' discs, on top of their radii
    robot_radius_m: float | None = None  # None: the largest radius among the scenario's robots


@dataclass(frozen=True)
class LoopPeriods:
    """How often the loop does each periodic task."""

    loop_s: float = 0.01
    fusion_s: float = 0.01  # fusing is cheap (µs): a sighting reaches the map within a loop pass
    map_s: float = 2.0  # full map update on the map key
    fleet_s: float = 0.1  # FleetView (robot positions) on the edge/fleet key
    metrics_s: float = 1.0
    log_s: float = 10.0
    repair_s: float = 0.25  # how often the sightings ledger's gaps are looked at (edge_server.ledger)
    state_s: float = 1.0  # the state is saved at most this often (and on stop)


@dataclass(frozen=True)
class EdgeConfig:
    """The edge server's settings (the module docstring)."""

    fleet: str = "demo"
    edge_id: str = "edge-1"
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    periods: LoopPeriods = field(default_factory=LoopPeriods)
    tasks: bool = True  # hand out pick-up/drop-off goals when robots reach theirs
    loop_priority: int = 0  # the loop thread under SCHED_FIFO at this priority (0: normal)
    fleet_max_age_s: float = 1.0  # a robot whose last pose is older than this is left out of FleetView
    routes: RouteConfig = field(default_factory=RouteConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    seed: int = 0
    state_path: Path | None = None  # durable state (edge_server.persist): resumed on start, saved on change
    standby: bool = False  # start as a standby: follow the active edge, take over when its token goes
    standby_grace_s: float = 1.0  # a standby waits this long after start before it may take over
    # what a message must be to count: seqs, evidence, bounds (edge_server.trust)
    trust: TrustConfig = field(default_factory=TrustConfig)
    # how robots blocked by others get a way out: a detour, or yielding by priority (edge_server.deadlock)
    deadlock: DeadlockConfig = field(default_factory=DeadlockConfig)


__all__ = ["EdgeConfig", "LoopPeriods", "PlanningConfig"]
