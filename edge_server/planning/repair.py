"""The quick repair as a planner (`make_planner("repair")`): the edge's detour for routes a map change
blocked, sent at once and refined by the planning tick later.

The grid optimum on the inflated grid (one multi-source search for the whole batch), tautened, and
validated: milliseconds, in the caller's thread. The tautened paths are validated, not the grid paths:
a tautened path is made of exactly checked shortcuts and grid segments, so checking it covers the grid
segments it kept, with far fewer segments. A problem without a grid path fails NO_PATH, one whose
tautened path is not valid INVALID_PATH (the planning tick then tries with its planner, and says why).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import ClassVar

from edge_server.planning.anyangle import tauten_many
from edge_server.planning.base import (
    PlanBudget,
    PlanFailure,
    PlanProblem,
    PlanResult,
    finish_validated,
    register,
)
from edge_server.planning.gridsearch import grid_paths
from edge_server.planning.world import PlanningWorld


@register("repair")
class RepairPlanner:
    """Grid optimum, tautened, validated (the module docstring); budgets and seeds do not apply.
    `reach`: search no farther along the grid than `reach` times the batch's longest straight start-goal
    distance plus `reach_pad_m` (a local detour: a problem whose path is longer fails NO_PATH)."""

    name: ClassVar[str] = "repair"

    def __init__(self, reach: float | None = None, reach_pad_m: float = 4.0) -> None:
        if reach is not None and not reach >= 1.0:
            raise ValueError(f"reach must be at least 1, got {reach}")
        self.reach = reach
        self.reach_pad_m = reach_pad_m

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        t0 = time.perf_counter()
        limit = math.inf
        if self.reach is not None and problems:
            longest = max(math.dist(p.start, p.goal) for p in problems)
            limit = self.reach * longest + self.reach_pad_m
        found = [
            (i, path) for i, path in enumerate(grid_paths(world, problems, limit_m=limit)) if path is not None
        ]
        paths = tauten_many(world, [path for _, path in found])
        results = [PlanResult.failed(PlanFailure.NO_PATH) for _ in problems]
        for (i, _), path, ok in zip(found, paths, world.paths_valid(paths), strict=True):
            results[i] = (
                finish_validated(path, t0=t0, iterations=0)
                if ok
                else PlanResult.failed(PlanFailure.INVALID_PATH)
            )
        return results


__all__ = ["RepairPlanner"]
