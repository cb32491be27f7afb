"""`tiered`, the live fleet's planner: the exact shortest path first, the method's annealing only where
that path comes too close to another robot in time, within a small budget.

Every problem of a batch is solved by the fast planner (`visibility`, the exact visibility-graph
optimum) for a robot `clearance_m` larger than it is (on the robot's own size where that finds no
path): a shortest path grazes the corners it turns round, and a robot that grazes a shelf sees it in
its avoidance range and slows down. A path that keeps its separation from the other robots' routes in
time (no `conflicts` with the problem's `avoid` routes, at its speed) is final: annealing it could
only lengthen it. Of the problems whose path conflicts, the `max_refined` that meet the fewest routes
are solved again together, as one batch, by the refining planner (`sa`, with the time-aware separation
energy), each against the routes its path meets only (the separation term costs per route), within
`refine_budget_s` and what is left of the tick's budget; each keeps the candidate with the fewest
conflicting time steps against all the routes, then the shorter one. A refinement that fails, runs
out of budget or conflicts more keeps the fast path: the fast answer is never lost.

Two options bound the refinement's cost further, both off by default: `refine_from_fast` anneals from
the fast path itself (`plan_from`, where the refining planner has it: no second graph search, but only
the one homotopy to start from), and `refine_share` gives it at most that share of the time the fast
planner took on the batch, so that a tick costs at most about (1 + `refine_share`) times the fast
planner's plus the separation checks. With both on (0.5) the 50-robot large hall ran with more deadlocks
and a collision (docs/benchmarks/throughput-notes.md); the default keeps the refinement's own searches
and its 0.3 s.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any, ClassVar

from edge_server.planning.base import (
    PlanBudget,
    PlanProblem,
    PlanResult,
    make_planner,
    register,
)
from edge_server.planning.separation import conflicting_routes, conflicts
from edge_server.planning.world import PlanningWorld

KEPT_WORLDS = 4  # clearance worlds kept (`TieredPlanner.with_clearance`)


@register("tiered")
class TieredPlanner:
    """The fast planner's paths, refined by `refine` where they conflict (the module docstring).
    `refine_options` go to the refining planner (e.g. `SAConfig` fields)."""

    name: ClassVar[str] = "tiered"

    def __init__(
        self,
        fast: str = "visibility",
        refine: str = "sa",
        *,
        clearance_m: float = 0.15,
        max_refined: int = 4,
        refine_budget_s: float = 0.3,
        refine_share: float | None = None,
        refine_from_fast: bool = False,
        **refine_options: Any,
    ) -> None:
        if fast == "tiered" or refine == "tiered":
            raise ValueError("the tiered planner cannot tier itself")
        self.fast = make_planner(fast)
        self.refine = make_planner(refine, **refine_options)
        self.clearance_m = clearance_m
        self.max_refined = max_refined
        self.refine_budget_s = refine_budget_s
        if refine_share is not None and not refine_share >= 0:
            raise ValueError(f"refine_share must be at least 0, got {refine_share}")
        self.refine_share = refine_share
        self.refine_from_fast = refine_from_fast
        self._grid = make_planner("repair")
        self._clear_base: tuple[PlanningWorld, PlanningWorld] | None = None  # (base map, with clearance)
        # (world, with clearance), the newest last: a tick kept to one-way lanes plans on a variant of
        # its world per lane group (edge_server.planning.lanes), so a few are kept, not only the last
        self._clear_worlds: list[tuple[PlanningWorld, PlanningWorld]] = []

    def with_clearance(self, world: PlanningWorld) -> PlanningWorld:
        """`world` for a robot `clearance_m` larger. What depends on the grid alone is built once per
        base map (`PlanningWorld.with_obstacles`); a new map version adds only its discovered
        obstacles."""
        if self.clearance_m <= 0:
            return world
        for seen, wide in self._clear_worlds:
            if seen is world:
                return wide
        base = world.base or world
        if self._clear_base is None or self._clear_base[0] is not base:
            wide_base = PlanningWorld(base.grid, robot_radius_m=base.robot_radius_m + self.clearance_m)
            self._clear_base = (base, wide_base)
        wide = self._clear_base[1]
        if world.extra_obstacles:
            wide = wide.with_obstacles(world.extra_obstacles)
        self._clear_worlds = [*self._clear_worlds[-(KEPT_WORLDS - 1) :], (world, wide)]
        return wide

    def _fast(
        self, world: PlanningWorld, problems: Sequence[PlanProblem], budget: PlanBudget, seed: int
    ) -> list[PlanResult]:
        """The fast planner's paths on the world with clearance; on `world` itself for the problems
        that have none there (a start or goal near a wall, a passage only the robot itself fits); and
        the quick grid route ("repair") for those the fast planner still fails (out of its budget on a
        loaded host)."""
        first = self.fast.plan(self.with_clearance(world), problems, budget=budget, seed=seed)
        for planner, where in ((self.fast, world), (self._grid, world)):
            again = [i for i, r in enumerate(first) if not r.ok]
            if not again or budget.cancelled() or (planner is self.fast and self.clearance_m <= 0):
                continue
            found = planner.plan(where, [problems[i] for i in again], budget=budget, seed=seed)
            for i, r in zip(again, found, strict=True):
                if r.ok or planner is self.fast:
                    first[i] = r
        return first

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        budget = budget or PlanBudget()
        t0 = time.perf_counter()
        first = self._fast(world, problems, budget, seed)
        fast_s = time.perf_counter() - t0
        near = [
            conflicting_routes(r.waypoints, p.avoid, speed_mps=p.speed_mps) if r.ok and p.avoid else []
            for p, r in zip(problems, first, strict=True)
        ]
        steps = [
            conflicts(r.waypoints, p.avoid, speed_mps=p.speed_mps) if n else 0
            for p, r, n in zip(problems, first, near, strict=True)
        ]
        checked_s = time.perf_counter() - t0
        # the fewest conflicting routes first: those the annealing can most likely keep apart from
        todo = sorted((i for i, n in enumerate(near) if n), key=lambda i: (len(near[i]), i))
        todo = sorted(todo[: self.max_refined])
        out = [_tagged(r, self.fast.name, steps[i]) for i, r in enumerate(first)]
        left = 0.0
        if todo and not budget.cancelled():
            left = self.refine_budget_s
            if self.refine_share is not None:
                left = min(left, self.refine_share * fast_s)
            if budget.time_budget_s is not None:
                left = max(0.0, min(left, budget.time_budget_s - checked_s))
            sub = PlanBudget(
                max_iterations=budget.max_iterations,
                time_budget_s=left,
                cancel=budget.cancel,
                give_way=budget.give_way,
            )
            # each refined problem keeps apart from the routes its shortest path meets only: the
            # separation energy costs per route, and the others are kept apart by the path already
            sub_problems = [
                replace(problems[i], avoid=tuple(problems[i].avoid[k] for k in near[i])) for i in todo
            ]
            plan_from = getattr(self.refine, "plan_from", None) if self.refine_from_fast else None
            if plan_from is not None:  # from the fast path: no second search
                start = [[first[i].waypoints] for i in todo]
                refined = plan_from(world, sub_problems, start, budget=sub, seed=seed)
            else:
                refined = self.refine.plan(world, sub_problems, budget=sub, seed=seed)
            for i, res in zip(todo, refined, strict=True):
                if not res.ok:
                    continue
                p = problems[i]
                n = conflicts(res.waypoints, p.avoid, speed_mps=p.speed_mps)
                if (n, res.length_m) < (steps[i], first[i].length_m):
                    out[i] = _tagged(res, self.refine.name, n)
        batch_s = time.perf_counter() - t0
        for r in out:
            r.info["batch_size"] = len(problems)
            r.info["batch_time_s"] = batch_s
            r.info["refined_in_batch"] = len(todo)
            r.info["fast_time_s"] = fast_s
            r.info["refine_budget_s"] = left
        return out


def _tagged(result: PlanResult, source: str, n_conflicts: int) -> PlanResult:
    """`result` with where it came from and how many time steps it conflicts, in its info."""
    result.info["source"] = source
    result.info["separation_conflicts"] = n_conflicts
    return result


__all__ = ["TieredPlanner"]
