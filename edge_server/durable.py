"""The edge's durable state wired to its server: resume from `state_path` on start, save on change (at
most every `state_period_s`, on a writer thread) and on stop; the file format is `edge_server.persist`."""

from __future__ import annotations

import concurrent.futures
import logging
from typing import TYPE_CHECKING

import numpy as np

from edge_server.persist import (
    EdgeState,
    PlanState,
    StateFileError,
    export_tasks,
    load_state,
    restore_tasks,
    save_state,
    set_aside,
)
from edge_server.routes import ReplanReason, RobotPlan

if TYPE_CHECKING:
    from edge_server.server import EdgeServer

log = logging.getLogger(__name__)


def export_state(edge: EdgeServer, now: int) -> EdgeState:
    """What `edge` resumes from after a restart (copies: safe to hand to another thread)."""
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
        for rid, p in sorted(edge.plans.items())
    ]
    return EdgeState(
        edge_id=edge.cfg.edge_id,
        fleet=edge.cfg.fleet,
        term=edge.term,
        saved_ns=now,
        fusion=edge.fusion.export_state(),
        plans=plans,
        tasks=export_tasks(edge.tasks),
        sightings=edge.metrics.sightings.marks(),  # same pass as the map: the marks never run ahead of it
    )


def restore_state(edge: EdgeServer, state: EdgeState) -> None:
    """Make `state` `edge`'s: see `EdgeServer.restore_state`. Raises ValueError (nothing changed) when
    the state is for another fleet or map."""
    if state.fleet != edge.cfg.fleet:
        raise ValueError(f"the state is for fleet {state.fleet!r}, this edge serves {edge.cfg.fleet!r}")
    plans: dict[str, RobotPlan] = {}
    for ps in state.plans:
        pending = next((r for r in ReplanReason if r.value == ps.pending), None)
        plan = RobotPlan(
            ps.robot_id,
            ps.radius_m,
            goal=ps.goal,
            waypoints=None if ps.waypoints is None else np.asarray(ps.waypoints, dtype=float).reshape(-1, 2),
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
    edge.metrics.sightings.check(state.sightings)
    edge.fusion.restore_state(state.fusion)  # validates before it changes anything
    edge.metrics.sightings.restore(state.sightings)
    edge.plans = plans
    restore_tasks(edge.tasks, state.tasks)
    edge.term = max(edge.term, state.term + 1)


class StateKeeper:
    """Resumes `edge` from `edge.cfg.state_path` and keeps that file current; does nothing without one."""

    def __init__(self, edge: EdgeServer) -> None:
        self.edge = edge
        self._saved_signature: tuple[object, ...] | None = None
        self._save_future: concurrent.futures.Future[None] | None = None
        self._writer = (
            concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="state-writer")
            if edge.cfg.state_path is not None
            else None
        )

    def resume(self) -> None:
        """Resume from `cfg.state_path` when it holds a state; a damaged one is set aside, never loaded."""
        edge = self.edge
        path = edge.cfg.state_path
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
            edge.restore_state(state)
        except ValueError as err:
            log.error(
                "cannot resume from %s: %s; starting fresh, the file is kept as %s",
                path,
                err,
                set_aside(path),
            )
            return
        log.info(
            "resumed from %s: map v%d, %d robot plan(s), sightings of %d robot(s), saved term %d -> term %d",
            path,
            edge.fusion.version,
            len(edge.plans),
            len(state.sightings),
            state.term,
            edge.term,
        )

    def _signature(self) -> tuple[object, ...]:
        """Changes whenever anything saved changes (cheap: no grid copies)."""
        edge = self.edge
        return (
            edge.term,
            edge.fusion.version,
            edge.fusion.scans_integrated,
            edge.metrics.sightings.taken,
            tuple(
                (rid, p.seq, p.goal.goal_id if p.goal else "", p.goals_reached, p.goal_reached_ns)
                for rid, p in edge.plans.items()
            ),
        )

    def save_if_due(self, now: int) -> None:
        """Hand the state to the writer thread when the period is up and anything saved changed."""
        edge = self.edge
        if self._writer is None or not edge.due("state", now, edge.cfg.state_period_s):
            return
        if self._save_future is not None and not self._save_future.done():
            return  # the previous write is still going: try again next period
        signature = self._signature()
        if signature == self._saved_signature:
            return
        self._saved_signature = signature
        self._save_future = self._writer.submit(self._write, edge.export_state(now))

    def _write(self, state: EdgeState) -> None:
        path = self.edge.cfg.state_path
        assert path is not None
        try:
            save_state(path, state)
        except OSError as err:  # the edge keeps serving; the previous file is intact
            log.error("cannot save the state to %s: %s", path, err)
            self._saved_signature = None

    def save_on_stop(self) -> None:
        """Finish the pending write, then save the state as it is now."""
        if self._writer is None:
            return
        self._writer.shutdown(wait=True)
        self._write(self.edge.export_state(self.edge.clock_ns()))


__all__ = ["StateKeeper", "export_state", "restore_state"]
