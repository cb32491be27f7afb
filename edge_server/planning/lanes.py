"""Any planner, keeping to a scenario's one-way lanes (shared.maps.lanes).

The problems of a batch are grouped by the lanes closed to them (`closed_lanes`: a lane whose direction
the route's goal lies against from its start); each group is planned by the wrapped planner in one call,
on the batch's world with its closed lanes added as obstacles. A door split into two lanes, one each way,
so costs a batch at most two calls of the planner. The variant worlds share the base map's tables
(`PlanningWorld.plus`) and are kept per world until the next world comes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

from edge_server.planning.base import PlanBudget, Planner, PlanProblem, PlanResult, make_planner
from edge_server.planning.world import PlanningWorld
from shared.maps.lanes import Lane, closed_lanes


class LanePlanner:
    """`inner`'s routes, each kept out of the lanes closed to it."""

    name: ClassVar[str] = "lanes"

    def __init__(self, inner: Planner, lanes: Sequence[Lane]) -> None:
        self.inner = inner
        self.lanes = tuple(lanes)
        self._world: PlanningWorld | None = None  # the world the variants below were made from
        self._variants: dict[tuple[int, ...], PlanningWorld] = {}  # closed lanes -> world

    def variant(self, world: PlanningWorld, closed: tuple[int, ...]) -> PlanningWorld:
        """`world` with the lanes `closed` (indices) as obstacles."""
        if self._world is not world:
            self._world, self._variants = world, {}
        found = self._variants.get(closed)
        if found is None:
            found = self._variants[closed] = world.plus([self.lanes[k].obstacle() for k in closed])
        return found

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        groups: dict[tuple[int, ...], list[int]] = {}
        for i, p in enumerate(problems):
            groups.setdefault(closed_lanes(self.lanes, p.start, p.goal, world.robot_radius_m), []).append(i)
        out: list[PlanResult | None] = [None] * len(problems)
        for closed, idx in groups.items():
            found = self.inner.plan(
                self.variant(world, closed), [problems[i] for i in idx], budget=budget, seed=seed + idx[0]
            )
            for i, res in zip(idx, found, strict=True):
                out[i] = res
        assert all(r is not None for r in out)
        return [r for r in out if r is not None]


def lane_planner(name: str, lanes: Sequence[Lane] = (), **options: Any) -> Planner:
    """The planner `name` (`make_planner`), kept to `lanes` when there are any."""
    planner = make_planner(name, **options)
    return LanePlanner(planner, lanes) if lanes else planner


__all__ = ["LanePlanner", "lane_planner"]
