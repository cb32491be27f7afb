"""`tiered`, the live fleet's planner: the exact shortest path first, the method's annealing only where
that path comes too close to another robot in time.

Every problem of a batch is solved by the fast planner (`visibility`, the exact visibility-graph
optimum). A path that keeps its separation from the other robots' routes in time (no `conflicts` with
the problem's `avoid` routes, at its speed) is final: annealing it could only lengthen it. The problems
whose shortest path conflicts are solved again together, as one batch, by the refining planner (`sa`,
with the time-aware separation energy) within what is left of the budget; each keeps the candidate with
the fewest conflicting time steps, then the shorter one. A refinement that fails, runs out of budget or
conflicts more keeps the shortest path: the fast answer is never lost.

Measured on the live fleet (docs/benchmarks/throughput.md): in a batch most robots' shortest paths
conflict with no one, so a tick costs about the fast planner's time per problem and `sa` works only
where the joint terms matter.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, ClassVar

from edge_server.planning.base import (
    PlanBudget,
    PlanProblem,
    PlanResult,
    make_planner,
    register,
)
from edge_server.planning.separation import conflicts
from edge_server.planning.world import PlanningWorld


@register("tiered")
class TieredPlanner:
    """The fast planner's paths, refined by `refine` where they conflict (the module docstring).
    `refine_options` go to the refining planner (e.g. `SAConfig` fields)."""

    name: ClassVar[str] = "tiered"

    def __init__(self, fast: str = "visibility", refine: str = "sa", **refine_options: Any) -> None:
        if fast == "tiered" or refine == "tiered":
            raise ValueError("the tiered planner cannot tier itself")
        self.fast = make_planner(fast)
        self.refine = make_planner(refine, **refine_options)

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
        first = self.fast.plan(world, problems, budget=budget, seed=seed)
        near = [
            conflicts(r.waypoints, p.avoid, speed_mps=p.speed_mps) if r.ok and p.avoid else 0
            for p, r in zip(problems, first, strict=True)
        ]
        fast_s = time.perf_counter() - t0
        todo = [i for i, n in enumerate(near) if n > 0]
        out = [_tagged(r, self.fast.name, near[i]) for i, r in enumerate(first)]
        if todo and not budget.cancelled():
            left = None if budget.time_budget_s is None else max(0.0, budget.time_budget_s - fast_s)
            sub = PlanBudget(
                max_iterations=budget.max_iterations,
                time_budget_s=left,
                cancel=budget.cancel,
                give_way=budget.give_way,
            )
            refined = self.refine.plan(world, [problems[i] for i in todo], budget=sub, seed=seed)
            for i, res in zip(todo, refined, strict=True):
                if not res.ok:
                    continue
                p = problems[i]
                n = conflicts(res.waypoints, p.avoid, speed_mps=p.speed_mps)
                if (n, res.length_m) < (near[i], first[i].length_m):
                    out[i] = _tagged(res, self.refine.name, n)
        batch_s = time.perf_counter() - t0
        for r in out:
            r.info["batch_size"] = len(problems)
            r.info["batch_time_s"] = batch_s
            r.info["refined_in_batch"] = len(todo)
        return out


def _tagged(result: PlanResult, source: str, n_conflicts: int) -> PlanResult:
    """`result` with where it came from and how many time steps it conflicts, in its info."""
    result.info["source"] = source
    result.info["separation_conflicts"] = n_conflicts
    return result


__all__ = ["TieredPlanner"]
