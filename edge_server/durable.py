"""The edge's durable state kept current: resume from `state_path` when the edge is configured, save on
change (at most every `state_s`, on a writer thread) and on stop; the file format is edge_server.persist.

What is saved: the fused map, every robot's goal and route, the task generator's position, the term and
the sightings ledger's marks (taken in the same pass as the map: the marks never run ahead of it).
"""

from __future__ import annotations

import concurrent.futures
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from edge_server.fleet_state import FleetState
from edge_server.fusion import FusionState
from edge_server.ledger import SightingLedger
from edge_server.persist import EdgeState, PlanState, StateFileError, load_state, save_state, set_aside
from edge_server.routes import ReplanReason, RobotPlan
from edge_server.tasks import TaskGenerator

log = logging.getLogger(__name__)


class SavedMap(Protocol):
    """The fused map's side of the saved state (edge_server.fusion.FusedMap)."""

    @property
    def version(self) -> int: ...

    @property
    def scans_integrated(self) -> int: ...

    def export_state(self) -> FusionState: ...

    def restore_state(self, state: FusionState) -> None: ...


@dataclass(frozen=True)
class StateFile:
    """Which edge saves where: the edge and fleet a state must be for, the file (None: none), and how
    often it may be saved."""

    edge_id: str
    fleet: str
    path: Path | None
    period_s: float


class StateKeeper:
    """Resumes `state` (with the map, ledger and tasks) from its file and keeps that file current; does
    nothing without one. `due(now)` says whether the save period is up."""

    def __init__(
        self,
        state: FleetState,
        *,
        file: StateFile,
        fusion: SavedMap,
        ledger: SightingLedger,
        tasks: TaskGenerator,
        due: Callable[[int], bool],
        clock_ns: Callable[[], int],
    ) -> None:
        self._state = state
        self._file = file
        self._fusion = fusion
        self._ledger = ledger
        self._tasks = tasks
        self._due = due
        self._clock_ns = clock_ns
        self._saved_signature: tuple[object, ...] | None = None
        self._save_future: concurrent.futures.Future[None] | None = None
        self._writer = (
            concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="state-writer")
            if file.path is not None
            else None
        )

    # ---- the state ------------------------------------------------------------------------------------
    def export(self, now: int) -> EdgeState:
        """What the edge resumes from after a restart (copies: safe to hand to another thread)."""
        plans = [_plan_state(rid, p) for rid, p in sorted(self._state.plans.items())]
        return EdgeState(
            edge_id=self._file.edge_id,
            fleet=self._file.fleet,
            term=self._state.term,
            saved_ns=now,
            fusion=self._fusion.export_state(),
            plans=plans,
            tasks=self._tasks.export_state(),
            sightings=self._ledger.marks(),  # same pass as the map: the marks never run ahead of it
        )

    def restore(self, saved: EdgeState) -> None:
        """Take over `saved`: the fused map (same version and discovered obstacles), goals, routes and
        the task generator; the term becomes newer than the saved one, so the routes this edge re-sends
        from each robot's pose outrank the ones it sent before. Raises ValueError (nothing changed) when
        the state is for another fleet or map."""
        if saved.fleet != self._file.fleet:
            raise ValueError(f"the state is for fleet {saved.fleet!r}, this edge serves {self._file.fleet!r}")
        plans = {ps.robot_id: _plan(ps) for ps in saved.plans}
        self._ledger.check(saved.sightings)
        self._fusion.restore_state(saved.fusion)  # validates before it changes anything
        self._ledger.restore(saved.sightings)
        self._state.plans = plans
        self._tasks.restore_state(saved.tasks)
        self._state.term = max(self._state.term, saved.term + 1)

    def resume(self) -> None:
        """Resume from the file when it holds a state; a damaged one is set aside, never loaded."""
        path = self._file.path
        if path is None:
            return
        try:
            saved = load_state(path)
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
            self.restore(saved)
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
            self._fusion.version,
            len(self._state.plans),
            len(saved.sightings),
            saved.term,
            self._state.term,
        )

    # ---- saving -----------------------------------------------------------------------------------------
    def _signature(self) -> tuple[object, ...]:
        """Changes whenever anything saved changes (cheap: no grid copies)."""
        return (
            self._state.term,
            self._fusion.version,
            self._fusion.scans_integrated,
            self._ledger.taken,
            tuple(
                (rid, p.seq, p.goal.goal_id if p.goal else "", p.goals_reached, p.goal_reached_ns)
                for rid, p in self._state.plans.items()
            ),
        )

    def save_if_due(self, now: int) -> None:
        """Hand the state to the writer thread when the period is up and anything saved changed."""
        if self._writer is None or not self._due(now):
            return
        if self._save_future is not None and not self._save_future.done():
            return  # the previous write is still going: try again next period
        signature = self._signature()
        if signature == self._saved_signature:
            return
        self._saved_signature = signature
        self._save_future = self._writer.submit(self._write, self.export(now))

    def _write(self, saved: EdgeState) -> None:
        path = self._file.path
        assert path is not None
        try:
            save_state(path, saved)
        except OSError as err:  # the edge keeps serving; the previous file is intact
            log.error("cannot save the state to %s: %s", path, err)
            self._saved_signature = None

    def save_on_stop(self) -> None:
        """Finish the pending write, then save the state as it is now."""
        if self._writer is None:
            return
        self._writer.shutdown(wait=True)
        self._write(self.export(self._clock_ns()))


def _plan_state(robot_id: str, p: RobotPlan) -> PlanState:
    """The durable part of robot `robot_id`'s plan."""
    return PlanState(
        robot_id=robot_id,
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


def _plan(ps: PlanState) -> RobotPlan:
    """A saved plan as the edge keeps it; an unreached goal without a route asks for one."""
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
        pending=next((r for r in ReplanReason if r.value == ps.pending), None),
    )
    if plan.goal is not None and plan.waypoints is None and not plan.goal_reached_ns:
        plan.request(ReplanReason.GOAL)
    return plan


__all__ = ["StateFile", "StateKeeper"]
