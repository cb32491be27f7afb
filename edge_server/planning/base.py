"""The planner interface every planner implements, and the registry that picks one by name.

Like Nav2's planner plugins: one interface (`Planner.plan`), planners named in config, a cancel check
handed to the planner, and typed failures (`PlanFailure`) mapped to result codes. A planner solves a
batch of (start, goal) problems on one `PlanningWorld` in one call; batch-capable planners (`sa`) solve
them together, the others loop.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np
import numpy.typing as npt

from edge_server.planning.world import PlanningWorld

if TYPE_CHECKING:  # separation imports torch; choosing `astar` must not
    from edge_server.planning.separation import TimedPath


class PlanFailure(StrEnum):
    """Why a problem has no valid path (the result code)."""

    NONE = ""
    START_BLOCKED = "start_blocked"  # the start is inside an (inflated) obstacle or off the map
    GOAL_BLOCKED = "goal_blocked"
    NO_PATH = "no_path"  # start and goal are not connected
    INVALID_PATH = "invalid_path"  # the planner's best path failed exact validation and could not be refined
    CANCELLED = "cancelled"
    TIMEOUT = "timeout"
    UNAVAILABLE = "unavailable"  # an optional dependency (e.g. OMPL) is not installed


@dataclass(frozen=True)
class PlanProblem:
    """One query, in map-frame metres.

    avoid: other robots' planned routes to keep away from in time as well as space (planners that support
    it, `sa`, add a soft time-aware separation penalty; the others ignore it); speed_mps: this robot's
    nominal speed, which dates each point of its path (its arrival time = arc length / speed).
    """

    start: tuple[float, float]
    goal: tuple[float, float]
    avoid: tuple[TimedPath, ...] = ()
    speed_mps: float = 0.5


@dataclass(frozen=True)
class PlanBudget:
    """How long a planner may work: iterations and/or wall time, and a cancel check polled between steps.

    give_way: called between steps by planners that iterate (`sa`); it may block while the caller has
    more urgent work (the edge's quick repair of a blocked route) and returns the seconds it waited, which
    do not count against `time_budget_s`."""

    max_iterations: int | None = None
    time_budget_s: float | None = None
    cancel: Callable[[], bool] | None = None
    give_way: Callable[[], float] | None = None

    def deadline(self, t0: float) -> float | None:
        return None if self.time_budget_s is None else t0 + self.time_budget_s

    def cancelled(self) -> bool:
        return bool(self.cancel and self.cancel())

    def waited_s(self) -> float:
        """`give_way()`: the seconds it blocked (0.0 without one)."""
        return self.give_way() if self.give_way is not None else 0.0


@dataclass(frozen=True)
class PlanResult:
    """A planner's answer for one problem.

    waypoints: (P, 2) metres, start and goal included; (0, 2) when there is no path.
    length_m is the true length Σ L_i of the polyline (inf without a path).
    """

    ok: bool
    waypoints: npt.NDArray[np.float64]
    length_m: float
    iterations: int
    time_s: float
    failure: PlanFailure = PlanFailure.NONE
    info: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def failed(failure: PlanFailure, *, time_s: float = 0.0, iterations: int = 0, **info: Any) -> PlanResult:
        return PlanResult(False, np.zeros((0, 2)), float("inf"), iterations, time_s, failure, dict(info))

    def to_json(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "waypoints": [[round(float(x), 4), round(float(y), 4)] for x, y in self.waypoints],
            "length": round(self.length_m, 6) if np.isfinite(self.length_m) else None,
            "iterations": self.iterations,
            "plan_time_s": round(self.time_s, 6),
            **({"failure": str(self.failure)} if self.failure else {}),
        }


def path_length(waypoints: npt.ArrayLike) -> float:
    """Σ L_i of a polyline (P, 2)."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    return float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1))) if len(w) > 1 else 0.0


def finish(
    world: PlanningWorld,
    waypoints: npt.ArrayLike | None,
    *,
    t0: float,
    iterations: int,
    **info: Any,
) -> PlanResult:
    """Validate a candidate path segment by segment against the exact geometry and wrap it in a result.

    A path that fails validation is never passed: it comes back with ok = False (INVALID_PATH).
    """
    elapsed = time.perf_counter() - t0
    if waypoints is None:
        return PlanResult.failed(PlanFailure.NO_PATH, time_s=elapsed, iterations=iterations, **info)
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if len(w) < 2 or not world.path_valid(w):
        return PlanResult.failed(PlanFailure.INVALID_PATH, time_s=elapsed, iterations=iterations, **info)
    return finish_validated(w, t0=t0, iterations=iterations, **info)


def finish_validated(waypoints: npt.ArrayLike, *, t0: float, iterations: int, **info: Any) -> PlanResult:
    """`finish` for a path the caller has just validated, as this very array, against the same world (a
    planner that checks all its batch's paths in one vectorized call): wrapped without a second check."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    elapsed = time.perf_counter() - t0
    return PlanResult(True, w, path_length(w), iterations, elapsed, PlanFailure.NONE, dict(info))


def check_endpoints(world: PlanningWorld, problem: PlanProblem) -> PlanFailure:
    """START_BLOCKED / GOAL_BLOCKED when an endpoint is not a free point for this robot, else NONE."""
    if not world.point_free(problem.start):
        return PlanFailure.START_BLOCKED
    if not world.point_free(problem.goal):
        return PlanFailure.GOAL_BLOCKED
    return PlanFailure.NONE


class Planner(Protocol):
    """What every planner provides. `plan` returns one result per problem, in order."""

    name: ClassVar[str]

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]: ...


class SequentialPlanner:
    """Base for planners that solve one problem at a time: subclasses implement `plan_one`."""

    name: ClassVar[str] = ""

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        budget = budget or PlanBudget()
        results = []
        for i, problem in enumerate(problems):
            if budget.cancelled():
                results.append(PlanResult.failed(PlanFailure.CANCELLED))
                continue
            t0 = time.perf_counter()
            bad = check_endpoints(world, problem)
            if bad:
                results.append(PlanResult.failed(bad, time_s=time.perf_counter() - t0))
                continue
            results.append(self.plan_one(world, problem, budget=budget, seed=seed + i, t0=t0))
        return results

    def plan_one(
        self, world: PlanningWorld, problem: PlanProblem, *, budget: PlanBudget, seed: int, t0: float
    ) -> PlanResult:
        raise NotImplementedError


PlannerFactory = Callable[..., Planner]
_REGISTRY: dict[str, PlannerFactory] = {}
# Built-in planners by name and the module that registers each, loaded on first use like Nav2's
# plugins: choosing `astar` does not import torch, choosing `sa` does not import OMPL.
BUILTIN_PLANNERS: dict[str, str] = {
    "sa": "edge_server.planning.sa",
    "astar": "edge_server.planning.gridsearch",
    "thetastar": "edge_server.planning.gridsearch",
    "anyangle": "edge_server.planning.anyangle",
    "apf": "edge_server.planning.apf",
    "rrtstar": "edge_server.planning.rrtstar",
    "visibility": "edge_server.planning.visibility",
    "repair": "edge_server.planning.repair",
    "tiered": "edge_server.planning.tiered",
}


def register(name: str) -> Callable[[PlannerFactory], PlannerFactory]:
    """Class decorator: make a planner available to `make_planner(name)`."""

    def deco(factory: PlannerFactory) -> PlannerFactory:
        if name in _REGISTRY:
            raise ValueError(f"planner {name!r} registered twice")
        _REGISTRY[name] = factory
        return factory

    return deco


def planner_names() -> list[str]:
    return sorted(set(_REGISTRY) | set(BUILTIN_PLANNERS))


def make_planner(name: str, **options: Any) -> Planner:
    """The planner registered under `name`, built with `options`; ValueError naming the choices otherwise."""
    if name not in _REGISTRY and name in BUILTIN_PLANNERS:
        importlib.import_module(BUILTIN_PLANNERS[name])
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; choose one of {', '.join(planner_names())}") from None
    return factory(**options)
