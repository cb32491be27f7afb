"""The edge server: the fleet registry, map fusion, batched replanning and route leases, wired to a
`Transport`. This module owns the loop's lifecycle and runs its passes; edge_server.wiring builds the
parts and gives each what it needs.

One loop thread owns all state (edge_server.fleet_state): it drains the inboxes the transport fills
(never working inside a network callback). A pass is a pipeline of narrow stages, each given only the
collaborators it needs, never the server:

- ingest (edge_server.ingest): decode every payload strictly (a bad one is counted by reason and
  dropped) and dispatch it; sightings go through the evidence gate and the ledger into the map
  (edge_server.intake);
- fuse: `FusedMap.update` returns the `MapChange`, if any;
- replan (edge_server.replanning): the routes a change blocks, repaired at once, new goals answered at
  once, robots blocked by others given a way out (edge_server.deadlock), and the planning tick on the
  planner runner (edge_server.planner_runner) return route decisions;
- send (edge_server.sender): the decisions are published, and every route re-sent at `refresh_s`,
  releasing the next part of it (the lease).

Around them: the other edges and the roles (edge_server.peers, .roles), the saved state
(edge_server.durable) and the reports (edge_server.outputs). Lifecycle: the constructor builds the
parts (no I/O); `configure` resumes from the state file; `activate` subscribes, opens the publishers
and takes up the role; `deactivate` gives all that up and saves the state. `start` / `stop` do these
around the loop thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from edge_server.config import EdgeConfig, LoopPeriods, PlanningConfig
from edge_server.fleet_state import FleetState
from edge_server.fusion import FusedMap, MapChange
from edge_server.ledger import SightingLedger
from edge_server.metrics import EdgeMetrics
from edge_server.passtime import PassTimer
from edge_server.persist import EdgeState
from edge_server.registry import FleetRegistry
from edge_server.routes import RobotPlan
from edge_server.wiring import Basics, EdgeParts, build
from shared.bounds import Bounds
from shared.codec import encode
from shared.host import raise_thread_priority
from shared.maps.scenario import Scenario
from shared.messages import FleetView
from shared.transport import Handle, Publisher, Transport

if TYPE_CHECKING:
    from edge_server.rerun_view import RerunView

log = logging.getLogger(__name__)


class EdgeServer:
    """Serves one fleet on `transport` for `scenario`. Call `start()` then `stop()`; or, to drive the
    passes yourself, `activate()`, then `step()` as often as wanted, then `stop()`."""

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
        self.clock_ns = clock_ns
        basics = Basics.of(transport, scenario, self.cfg, clock_ns, view)
        self.keys = basics.keys
        self.parts: EdgeParts = build(basics)
        """The loop's parts (edge_server.wiring), for reading them one by one."""
        self._stop = threading.Event()
        self._pass_timer = PassTimer(window_s=self.cfg.periods.log_s)
        self._thread: threading.Thread | None = None
        self._configured = False
        self._handles: list[Handle] = []
        self._publishers: tuple[Publisher, Publisher] | None = None  # map, fleet view

    # ---- lifecycle --------------------------------------------------------------------------------
    def configure(self) -> None:
        """Resume from the state file (`EdgeConfig.state_path`) when it holds a state; once."""
        if not self._configured:
            self._configured = True
            self.parts.durable.resume()

    def activate(self) -> None:
        """Subscribe to the robots' and the other edges' keys, open the publishers and take up the role
        (the active role's token and queryables); configures the edge first if that was not done."""
        if self._publishers is not None:
            return
        self.configure()
        p, t = self.parts, self.transport
        self._handles = p.inboxes.subscribe(t, self.keys) + p.peers.subscribe(t, self.keys)
        p.roles.activate(self.clock_ns())
        # never stall the loop; robots that may not read each other's poses see each other in the view
        self._publishers = (
            t.publisher(self.keys.map(), droppable=True),
            t.publisher(self.keys.fleet_view(), droppable=True),
        )
        log.info(
            "edge %s %s fleet %r (term %d)",
            self.cfg.edge_id,
            "serving" if self.active else "standing by for",
            self.cfg.fleet,
            self.term,
        )

    def deactivate(self) -> None:
        """Stop the planner, give up the role and the subscriptions, and save the state (of an edge that
        was configured: one that never resumed saves nothing over its file)."""
        p = self.parts
        p.planner_runner.shutdown()
        p.roles.close()
        for h in reversed(self._handles):
            h.close()
        self._handles = []
        if self._configured:
            p.durable.save_on_stop()
        p.metrics.log_summary()

    def start(self) -> None:
        """Activate the edge and run its loop on a thread of its own."""
        self.activate()
        self._thread = threading.Thread(target=self._run, name="edge-loop", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop (if it runs) and deactivate the edge."""
        self._stop.set()
        self.parts.inboxes.wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.deactivate()

    def _run(self) -> None:
        if self.cfg.loop_priority:  # a sighting's repair does not wait behind the host's other work
            raise_thread_priority(self.cfg.loop_priority, "the edge's loop", log=log)
        wake = self.parts.inboxes.wake
        while not self._stop.is_set():
            t0 = time.perf_counter()
            wake.clear()  # before the pass: a sighting that arrives during it wakes the next one
            try:
                self.step()
            except Exception:  # the edge keeps serving; the cause is in the log
                log.exception("edge loop step failed")
            wake.wait(max(0.0, self.cfg.periods.loop_s - (time.perf_counter() - t0)))

    # ---- one pass -------------------------------------------------------------------------------------
    def step(self) -> None:
        """One pass of the loop: ingest, fuse, replan, send, then the periodic reports; each stage timed
        (edge_server.passtime: the slowest pass of each window is logged by stage)."""
        p, periods, due = self.parts, self.cfg.periods, self.parts.basics.schedule.due
        timer = self._pass_timer
        timer.start()
        now = self.clock_ns()
        p.ingest.drain(now)
        timer.mark("ingest")
        if due("repair", now, periods.repair_s):
            p.sighting_repair.ask_again(now)
        p.peers.ingest(now)
        timer.mark("peers")
        if not self.active and not p.roles.standby_step(now):
            p.durable.save_if_due(now)
            timer.mark("save")
            timer.finish()
            return
        if due("fusion", now, periods.fusion_s) and (change := p.fusion.update(now)) is not None:
            timer.mark("fuse")
            self.reroute(change, now)
            timer.mark("reroute")
        p.sender.apply(p.replanner.collect(now), now)
        timer.mark("collect")
        p.plan_book.hand_out_tasks(now, self.cfg.routes.goal_dwell_s, self.cfg.routes.tasks_per_pass)
        timer.mark("tasks")
        if self.cfg.planning.fast_goals:
            p.sender.apply(p.replanner.answer_goals(now), now)
            timer.mark("goals")
        p.sender.apply(p.deadlocks.resolve(now), now)  # before the tick plans blocked robots again
        timer.mark("deadlocks")
        if p.planner_runner.inflight is None and due("plan", now, self.cfg.planning.period_s):
            p.replanner.start(now)
            timer.mark("tick")
        p.sender.resend(now, older_than_s=self.cfg.routes.refresh_s)
        timer.mark("resend")
        self._report(now, periods)
        timer.mark("report")
        p.durable.save_if_due(now)
        timer.mark("save")
        timer.finish()

    def reroute(self, change: MapChange, now: int) -> None:
        """Replan (and with `fast_repair`, repair and send at once) the routes `change` blocks; the
        planner gives way meanwhile."""
        if change.blocked_m is None:
            return  # cells were only cleared: no route can have become blocked
        p = self.parts
        with p.planner_runner.urgent():
            p.sender.apply(p.replanner.on_map_change(change, now), now)

    def _report(self, now: int, periods: LoopPeriods) -> None:
        if self._publishers is None:
            raise RuntimeError("the edge must be activated before it serves (EdgeServer.activate)")
        map_pub, fleet_pub = self._publishers
        p, due = self.parts, self.parts.basics.schedule.due
        if due("map", now, periods.map_s):
            map_pub.put(encode(p.fusion.to_map_update(full=True, base_version=None)))
        if due("fleet", now, periods.fleet_s):
            fleet_pub.put(encode(self.fleet_view(now)))
        if due("metrics", now, periods.metrics_s):
            p.outputs.refresh_metrics(now)
        if due("log", now, periods.log_s):
            p.metrics.log_summary()

    # ---- the public faces of the parts -------------------------------------------------------------
    @property
    def state(self) -> FleetState:
        """What the edge holds about its fleet (edge_server.fleet_state)."""
        return self.parts.basics.state

    @property
    def view(self) -> RerunView | None:
        """The live view the edge logs to, if it was given one."""
        return self.parts.basics.view

    @property
    def fusion(self) -> FusedMap:
        return self.parts.fusion

    @property
    def metrics(self) -> EdgeMetrics:
        return self.parts.metrics

    @property
    def sightings(self) -> SightingLedger:
        """Which sightings the edge holds (edge_server.ledger)."""
        return self.parts.sightings

    @property
    def plans(self) -> dict[str, RobotPlan]:
        """Every robot's plan, by id (`FleetState.plans`)."""
        return self.state.plans

    @property
    def registry(self) -> FleetRegistry:
        return self.state.registry

    @property
    def term(self) -> int:
        return self.state.term

    @property
    def active(self) -> bool:
        """The role: True while serving, False while standing by."""
        return self.state.active

    @property
    def edges_alive(self) -> set[str]:
        """The other edges whose alive/edge token is up."""
        return self.state.edges_alive

    @property
    def clock_offsets(self) -> dict[str, tuple[int, int]]:
        """robot id -> (edge clock − robot clock, ping round trip) as the robot last reported (ns)."""
        return self.state.clock_offsets

    @property
    def role_handles(self) -> list[Handle]:
        """The active role's queryables and token (`Roles.role_handles`); empty while standing by."""
        return self.parts.roles.role_handles

    @property
    def radius_m(self) -> float:
        """The radius routes are planned for (`Radii.default_m`)."""
        return self.parts.basics.radii.default_m

    def bounds_for(self, key: str, now_ns: int) -> Bounds:
        """What a payload on `key` taken at `now_ns` must be (`WireBounds`)."""
        return self.parts.bounds_for(key, now_ns)

    def wait_planning(self, timeout_s: float | None = None) -> None:
        """Wait (at most `timeout_s`) for the planning tick in flight, if any: its routes go out in the
        next pass."""
        self.parts.planner_runner.wait(timeout_s)

    def snapshot(self, now: int) -> dict[str, Any]:
        """The metrics snapshot with the fleet and plan state (`EdgeOutputs.snapshot`)."""
        return self.parts.outputs.snapshot(now)

    def fleet_view(self, now: int) -> FleetView:
        """The alive robots' recent positions and radii (`EdgeOutputs.fleet_view`)."""
        return self.parts.outputs.fleet_view(now)

    def export_state(self, now: int) -> EdgeState:
        """What this edge resumes from after a restart (`StateKeeper.export`)."""
        return self.parts.durable.export(now)

    def restore_state(self, state: EdgeState) -> None:
        """Take over `state` (`StateKeeper.restore`); raises ValueError (nothing changed) when it is for
        another fleet or map."""
        self.parts.durable.restore(state)

    def take_over(self, now: int) -> None:
        """Become the active edge (`Roles.take_over`)."""
        self.parts.roles.take_over(now)


__all__ = ["EdgeConfig", "EdgeServer", "LoopPeriods", "PlanningConfig"]
