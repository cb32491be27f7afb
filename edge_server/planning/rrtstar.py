"""`rrtstar`, the sampling baseline: OMPL's RRT* (Karaman & Frazzoli 2011) through the `ompl` wheels (2.x,
nanobind bindings), an optional dependency.

The state space is the plane (RealVectorStateSpace(2), bounded by the map), the objective the path length
(PathLengthOptimizationObjective). Collision checks use the planner-independent geometry of
`PlanningWorld`: states as `world.points_free` and motions as `world.segments_free` answer them (through
`clearance.FastValidator`, which decides most queries from certified distance bounds; a Python
MotionValidator, so every edge of the tree and of the simplified path is checked exactly rather than at a
sampling resolution). The solution is simplified with OMPL's PathSimplifier (`simplifyMax`:
vertex reduction, shortcutting, collapsing); info holds both lengths (raw_length_m, length_m is the
simplified one), and the path goes through `finish()` like every planner's.

Without `ompl` installed the planner still builds (`make_planner("rrtstar")`) and answers every problem with
PlanFailure.UNAVAILABLE. OMPL's console output is routed to this module's logger. OMPL's random generator is
process-global; it is reseeded for every problem (seed of the call + the problem's index), so with an
iteration budget (and no time budget) a seed gives the same path. Not thread-safe (global seed and log
handler): plan from one thread at a time.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import tempfile
import time
import weakref
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from importlib import metadata
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np

from edge_server.planning.base import (
    PlanBudget,
    PlanFailure,
    PlanProblem,
    PlanResult,
    SequentialPlanner,
    finish,
    path_length,
    register,
)
from edge_server.planning.clearance import FastValidator
from edge_server.planning.world import PlanningWorld

log = logging.getLogger(__name__)

INSTALL_HINT = "OMPL is not installed: pip install 'ompl>=2' (or the edgefleet[ompl] extra)"
# OMPL complains when the global seed is set after sampling started, but reseeding per problem is
# exactly what gives repeatable runs (the bindings' samplers take the new seed); not worth a warning
_EXPECTED_OMPL_ERRORS = ("Random number generation already started",)


@dataclass(frozen=True)
class RRTStarConfig:
    """Tuning of the RRT* baseline. Lengths in cells are multiplied by the map resolution."""

    time_budget_s: float = 1.0  # per problem, when the budget sets neither iterations nor time
    # longest tree edge; None: OMPL's default (0.2 × the map's diagonal), which on grid maps with narrow
    # aisles and doors spends most motions on walls (measured: fewer problems solved within 1 s)
    range_cells: float | None = 2.0
    goal_bias: float = 0.05
    rewire_factor: float = 1.1
    simplify: bool = True


@functools.cache
def load_ompl() -> SimpleNamespace | None:
    """OMPL's modules (ob, og, ou), its version and our motion validator class; None without OMPL.

    Imported on first use so that edgefleet runs without the optional dependency.
    """
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as exc:
        log.warning("%s (%s); the rrtstar planner answers UNAVAILABLE", INSTALL_HINT, exc)
        return None

    class WorldMotionValidator(ob.MotionValidator):  # type: ignore[misc]
        """Checks a motion (a straight segment in the plane) as `world.segments_free` does."""

        def __init__(self, si: Any, validator: FastValidator) -> None:
            super().__init__(si)
            self.validator = validator

        def checkMotion(self, s1: Any, s2: Any) -> bool:  # OMPL's name
            return self.validator.segment_free(s1[0], s1[1], s2[0], s2[1])

    try:
        ver = metadata.version("ompl")
    except metadata.PackageNotFoundError:  # a source build without package metadata
        ver = "unknown"
    log.debug("using OMPL %s", ver)
    return SimpleNamespace(ob=ob, og=og, ou=ou, MotionValidator=WorldMotionValidator, version=ver)


@contextlib.contextmanager
def _ompl_output_to_logging(ou: Any) -> Iterator[None]:
    """Route OMPL's console messages to this module's logger for the duration of the block.

    The bindings cannot subclass OMPL's OutputHandler, so messages go to a temporary file and are replayed
    (OMPL's errors and warnings as warnings, the rest as debug) when the block ends.
    """
    with tempfile.TemporaryDirectory(prefix="edgefleet-ompl-") as tmp:
        path = os.path.join(tmp, "ompl.log")
        handler = ou.OutputHandlerFile(path)
        ou.useOutputHandler(handler)
        try:
            yield
        finally:
            ou.restorePreviousOutputHandler()
            del handler  # closes the file
            _replay_ompl_log(path)


def _replay_ompl_log(path: str) -> None:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            text = f.read()
    except OSError:
        return
    messages: list[str] = []
    for line in text.splitlines():
        if line[:1].isspace() and messages:  # OMPL's continuation lines ("at line N in ...")
            messages[-1] += " " + line.strip()
        elif line.strip():
            messages.append(line.strip())
    for msg in messages:
        serious = msg.startswith(("Error:", "Warning:"))
        if serious and not any(e in msg for e in _EXPECTED_OMPL_ERRORS):
            log.warning("OMPL: %s", msg)
        else:
            log.debug("OMPL: %s", msg)


@register("rrtstar")
class RRTStarPlanner(SequentialPlanner):
    """OMPL's RRT* on the map's plane with exact collision checks; UNAVAILABLE without `ompl`.

    Budget: `time_budget_s` and/or `max_iterations` (RRT* iterations) per problem, whichever ends first
    (default `RRTStarConfig.time_budget_s` when neither is set), and the cancel check. Without an exact
    solution: CANCELLED, TIMEOUT (the time ran out) or NO_PATH (the iterations ran out). Result info:
    raw_length_m (before simplification), simplified, vertices of the raw path, ompl_status.
    """

    name: ClassVar[str] = "rrtstar"

    def __init__(self, config: RRTStarConfig | None = None, **overrides: Any) -> None:
        self.config = replace(config or RRTStarConfig(), **overrides)
        self._validators: weakref.WeakKeyDictionary[PlanningWorld, FastValidator] = (
            weakref.WeakKeyDictionary()
        )

    def _validator(self, world: PlanningWorld) -> FastValidator:
        validator = self._validators.get(world)
        if validator is None:
            validator = self._validators[world] = FastValidator(world)
        return validator

    @staticmethod
    def available() -> bool:
        """`ompl` can be imported."""
        return load_ompl() is not None

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        lib = load_ompl()
        if lib is None:
            return [PlanResult.failed(PlanFailure.UNAVAILABLE, reason=INSTALL_HINT) for _ in problems]
        with _ompl_output_to_logging(lib.ou):
            return super().plan(world, problems, budget=budget, seed=seed)

    def plan_one(
        self, world: PlanningWorld, problem: PlanProblem, *, budget: PlanBudget, seed: int, t0: float
    ) -> PlanResult:
        lib = load_ompl()
        assert lib is not None  # plan() answered UNAVAILABLE otherwise
        lib.ou.RNG.setSeed(seed % 0x7FFFFFFF + 1)  # OMPL's seed must be positive
        setup = self._setup(lib, world, problem)
        ss, planner = setup.ss, setup.planner
        time_budget_s = budget.time_budget_s
        if time_budget_s is None and budget.max_iterations is None:
            time_budget_s = self.config.time_budget_s
        deadline = None if time_budget_s is None else t0 + time_budget_s
        max_iterations = budget.max_iterations

        def stop() -> bool:
            if max_iterations is not None and planner.numIterations() >= max_iterations:
                return True
            if deadline is not None and time.perf_counter() >= deadline:
                return True
            return budget.cancelled()

        status = ss.solve(lib.ob.PlannerTerminationCondition(stop))
        iterations = int(planner.numIterations())
        info: dict[str, Any] = {"ompl_status": str(status)}
        if not ss.haveExactSolutionPath():
            elapsed = time.perf_counter() - t0
            if budget.cancelled():
                failure = PlanFailure.CANCELLED
            elif deadline is not None and time.perf_counter() >= deadline:
                failure = PlanFailure.TIMEOUT
            else:
                failure = PlanFailure.NO_PATH
            ss.clear()
            return PlanResult.failed(failure, time_s=elapsed, iterations=iterations, **info)
        return self._solution(world, ss, t0=t0, iterations=iterations, info=info)

    def _setup(self, lib: SimpleNamespace, world: PlanningWorld, problem: PlanProblem) -> _Setup:
        """OMPL's RRT* for `problem` on the map's plane, its checks answered by `world`'s validator."""
        ob, og = lib.ob, lib.og
        cfg = self.config
        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        x0, y0, x1, y1 = world.bounds
        bounds.setLow(0, x0)
        bounds.setLow(1, y0)
        bounds.setHigh(0, x1)
        bounds.setHigh(1, y1)
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        validator = self._validator(world)
        si.setStateValidityChecker(lambda s: validator.point_free(s[0], s[1]))
        motions = lib.MotionValidator(si, validator)
        si.setMotionValidator(motions)
        si.setup()

        ss = og.SimpleSetup(si)
        start, goal = space.allocState(), space.allocState()
        start[0], start[1] = problem.start
        goal[0], goal[1] = problem.goal
        ss.setStartAndGoalStates(start, goal)
        ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        planner = og.RRTstar(si)
        planner.setGoalBias(cfg.goal_bias)
        planner.setRewireFactor(cfg.rewire_factor)
        if cfg.range_cells is not None:
            planner.setRange(cfg.range_cells * world.resolution_m)
        ss.setPlanner(planner)
        return _Setup(ss, planner, (space, bounds, si, motions, start, goal))

    def _solution(
        self, world: PlanningWorld, ss: Any, *, t0: float, iterations: int, info: dict[str, Any]
    ) -> PlanResult:
        """The result of a solved problem: OMPL's path, simplified where that stays valid."""
        raw = _states_xy(ss.getSolutionPath())
        info.update(raw_length_m=path_length(raw), vertices=len(raw), simplified=False)
        waypoints = raw
        if self.config.simplify:
            ss.simplifySolution(0.0)  # 0: simplifyMax, a fixed amount of work (repeatable)
            simplified = _states_xy(ss.getSolutionPath())
            if world.path_valid(simplified):
                waypoints = simplified
                info["simplified"] = True
            else:
                log.warning("OMPL's simplified path failed validation; returning the raw RRT* path")
        ss.clear()
        return finish(world, waypoints, t0=t0, iterations=iterations, **info)


@dataclass(frozen=True)
class _Setup:
    """One problem's OMPL objects; `keep` holds the ones the setup only refers to (the space, the
    validators, the states), alive until the solve is done as they were as one function's locals."""

    ss: Any  # og.SimpleSetup
    planner: Any  # og.RRTstar
    keep: tuple[Any, ...]


def _states_xy(path: Any) -> np.ndarray[Any, np.dtype[np.float64]]:
    """(P, 2) the states of an OMPL PathGeometric in metres."""
    return np.array([(s[0], s[1]) for s in path.getStates()], dtype=float).reshape(-1, 2)
