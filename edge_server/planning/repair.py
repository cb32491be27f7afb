"""The quick repair as a planner (`make_planner("repair")`): the edge's detour for routes a map change
blocked, sent at once and refined by the planning tick later.

The grid optimum on the inflated grid (one multi-source search for the whole batch), tautened, and
validated: milliseconds, in the caller's thread. The tautened paths are validated, not the grid paths:
a tautened path is made of exactly checked shortcuts and grid segments, so checking it covers the grid
segments it kept, with far fewer segments. A problem without a grid path fails NO_PATH, one whose
tautened path is not valid INVALID_PATH (the planning tick then tries with its planner, and says why).
"""

from __future__ import annotations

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
    """Grid optimum, tautened, validated (the module docstring); budgets and seeds do not apply."""

    name: ClassVar[str] = "repair"

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        t0 = time.perf_counter()
        found = [(i, path) for i, path in enumerate(grid_paths(world, problems)) if path is not None]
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
