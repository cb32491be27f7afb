"""`sa`, the method's planner: simulated annealing over paths with the neural-network energy, on torch.

Energy (8)-(9): F = δ·F_l + (1 − δ)·F_z with F_l = Σ L_i² over the M path points and F_z = Σ_i Σ_k Z_i^k,
the penalty network's output for point i and obstacle k (`penalty.ObstacleField`), for the map's convex
obstacles (merged rectangles of the grid, the extra polygons and circles) inflated by the robot radius
plus a small margin. F_l is scaled by 1/ℓ² (ℓ = the straight-line distance / (M − 1)), which makes δ
independent of the problem's size; this is the method's δ chosen per problem. F_z is evaluated at the
path points and at `subsamples` points along each segment, so the energy also sees a chord that clips
a corner between two free points.

Search: B problems × C chains × M points in one tensor program; each problem has its own size class's
M_b, the batch is padded to the largest (padding on the goal, without penalty samples).
Each iteration proposes a neighbouring path for every chain, a preconditioned Langevin step: the
gradient of F preconditioned by the inverse of the length term's Hessian 2δ'A (A the second-difference
matrix, A⁻¹ applied as running sums; CHOMP's covariant step), inside a trust region of a few sigmoid
temperatures, plus Gaussian noise with covariance ∝ T·A⁻¹ (a discrete Brownian bridge; smooth, as in
STOMP). It accepts the proposal by the Metropolis rule
min(1, exp(−ΔF / T)), adapts each chain's step to its acceptance, cools the acceptance temperature T
and the sigmoid temperature (start soft, end sharp: at low temperature a point inside an obstacle sees
a flat penalty and sticks), ends with a noise-free quench, and keeps, per chain, the shortest path with
no penalty sample inside an obstacle. Chains start from the paths of graph searches on the inflated
grid (`anyangle`: any-angle shortest paths on the grid's corner lattice; and A*), resampled to M
points. Every returned path is validated segment by segment against the exact geometry; a segment
that clips an obstacle is refined by wrapping it round the obstacle's corners, the best initial path is
kept where annealing found nothing shorter, and a path that still fails comes back with ok = False.

A problem with `avoid` routes (other robots' plans, `separation.TimedPath`) adds their time-aware
separation penalty to F_z's share of the energy, for its own chains only; its best path is the one with
the fewest samples too close to another robot, then the shortest. Separation is soft: exact validation
stays obstacle-only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
import torch

from edge_server.planning.anyangle import anyangle_paths
from edge_server.planning.base import (
    PlanBudget,
    PlanFailure,
    PlanProblem,
    PlanResult,
    check_endpoints,
    finish,
    finish_validated,
    make_planner,
    path_length,
    register,
)
from edge_server.planning.gridsearch import grid_paths
from edge_server.planning.refine import drop_duplicates, refine_path
from edge_server.planning.sa_anneal import Annealer
from edge_server.planning.sa_batch import batch_points, sample_layout
from edge_server.planning.sa_batch import brownian_bridge as _bridge
from edge_server.planning.sa_batch import solve_second_difference as _solve_second_difference
from edge_server.planning.sa_config import SAConfig
from edge_server.planning.sa_energy import BatchEnergy, EnergyParts
from edge_server.planning.sa_field import Field, FieldCache
from edge_server.planning.separation import conflicts
from edge_server.planning.world import PlanningWorld

__all__ = ["SAConfig", "SimulatedAnnealingPlanner", "_bridge", "_solve_second_difference"]

FloatArray = npt.NDArray[np.float64]


@register("sa")
class SimulatedAnnealingPlanner:
    """The method's planner; solves all problems of a call together."""

    name: ClassVar[str] = "sa"

    def __init__(self, config: SAConfig | None = None, **overrides: Any) -> None:
        self.config = replace(config or SAConfig(), **overrides)
        self._fields = FieldCache(self.config)
        self._last_energy: Callable[[torch.Tensor, float], EnergyParts] | None = None

    @property
    def last_energy(self) -> Callable[[torch.Tensor, float], EnergyParts]:
        """The energy of the last `anneal` (or `plan`) batch: `(xs, t_sig)` → F and its gradient's parts
        (`BatchEnergy.energy`), to check the analytic gradient or inspect a run's energy landscape."""
        if self._last_energy is None:
            raise RuntimeError("no batch annealed yet")
        return self._last_energy

    def obstacle_field(self, world: PlanningWorld) -> Field:
        """The penalty network of `world`'s inflated obstacles (`penalty.ObstacleField`): the base map's
        built once per map and robot radius, a map version's discovered obstacles beside it
        (`sa_field.FieldCache`)."""
        return self._fields.field(world)

    def plan(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        return self.plan_from(world, problems, None, budget=budget, seed=seed)

    def plan_from(
        self,
        world: PlanningWorld,
        problems: Sequence[PlanProblem],
        initial_paths: Sequence[Sequence[FloatArray]] | None,
        *,
        budget: PlanBudget | None = None,
        seed: int = 0,
    ) -> list[PlanResult]:
        """`plan`, annealing from the given initial paths (per problem, valid paths on `world`) instead
        of the configured graph searches' (None): a caller that holds the shortest path already (the
        `tiered` planner) does not pay for a second search."""
        budget = budget or PlanBudget()
        t0 = time.perf_counter()
        if initial_paths is not None and len(initial_paths) != len(problems):
            raise ValueError(f"{len(initial_paths)} initial path lists for {len(problems)} problems")
        results: list[PlanResult | None] = [None] * len(problems)
        todo = []
        for i, problem in enumerate(problems):
            bad = check_endpoints(world, problem)
            if bad:
                results[i] = PlanResult.failed(bad, time_s=time.perf_counter() - t0)
            else:
                todo.append(i)
        budget.waited_s()  # the caller's urgent work first (also between the phases below)
        if initial_paths is None:
            initial = self.initial_paths(world, [problems[i] for i in todo])
        else:
            initial = [[np.asarray(p, dtype=float) for p in initial_paths[i]] for i in todo]
        budget.waited_s()
        solvable = [(i, paths) for i, paths in zip(todo, initial, strict=True) if paths]
        for i, paths in zip(todo, initial, strict=True):
            if not paths:
                results[i] = PlanResult.failed(PlanFailure.NO_PATH, time_s=time.perf_counter() - t0)
        # one tensor program for the whole batch: each problem anneals with its own size class's number of
        # points (the batch is padded to the largest, and the padding has no penalty samples), so a 5 m
        # problem does not pay the penalty evaluations of a 150 m one, and the per-iteration overhead is
        # paid once per batch rather than once per size class
        if solvable:
            best, iterations, stop = self.anneal(
                world,
                [paths for _, paths in solvable],
                budget,
                seed,
                problems=[problems[i] for i, _ in solvable],
            )
            if stop is PlanFailure.CANCELLED:
                for i, _ in solvable:
                    results[i] = PlanResult.failed(PlanFailure.CANCELLED, time_s=time.perf_counter() - t0)
            else:
                budget.waited_s()
                finished = self._finish_batch(
                    world,
                    best,
                    [paths for _, paths in solvable],
                    [problems[i] for i, _ in solvable],
                    t0=t0,
                    iterations=iterations,
                )
                for (i, _), result in zip(solvable, finished, strict=True):
                    results[i] = result
        batch_s = time.perf_counter() - t0
        out = []
        for r in results:
            assert r is not None
            r.info.setdefault("batch_size", len(problems))
            r.info.setdefault("batch_time_s", batch_s)
            out.append(r)
        return out

    def initial_paths(self, world: PlanningWorld, problems: Sequence[PlanProblem]) -> list[list[FloatArray]]:
        """Per problem, the initial paths of the configured graph searches on the inflated grid (valid
        paths only, duplicates dropped); an empty list means no search connected start and goal."""
        per_search: list[list[FloatArray | None]] = []
        for name in self.config.initial:
            if name == "astar":
                per_search.append(list(grid_paths(world, problems)))
            elif name == "anyangle":
                per_search.append(anyangle_paths(world, problems))
            else:
                found = make_planner(name).plan(world, problems)
                per_search.append([r.waypoints if r.ok else None for r in found])
        out: list[list[FloatArray]] = []
        for i in range(len(problems)):
            paths: list[FloatArray] = []
            for found_paths in per_search:
                p = found_paths[i]
                if p is not None and not any(len(q) == len(p) and np.allclose(q, p) for q in paths):
                    paths.append(p)
            out.append(paths)
        return out

    # ---- the annealer --------------------------------------------------------------------------
    def points_for(self, world: PlanningWorld, paths: list[FloatArray]) -> int:
        """M for a problem: its longest initial path over `spacing_cells`, rounded up to a size class."""
        cfg = self.config
        if cfg.points:
            return cfg.points
        need = math.ceil(max(path_length(p) for p in paths) / (cfg.spacing_cells * world.resolution_m)) + 1
        size = cfg.min_points
        while size < need and size < cfg.max_points:
            size *= 2
        return min(size, cfg.max_points)

    @torch.inference_mode()  # no autograd bookkeeping: the gradients are analytic
    def anneal(
        self,
        world: PlanningWorld,
        initial: list[list[FloatArray]],
        budget: PlanBudget,
        seed: int,
        *,
        points: int | None = None,
        problems: Sequence[PlanProblem] | None = None,
    ) -> tuple[list[FloatArray | None], int, PlanFailure]:
        """Anneal B problems, chain j of a problem starting from its initial path j mod (its number of
        initial paths); returns per problem the best feasible path (M_b, 2) or None. Problem b has its own
        number of points M_b (`points`, else its size class); the batch is padded to the largest, the
        padding points sitting on the goal (zero-length segments, no penalty samples), so one tensor
        program serves every size. Where `problems` (B) carry `avoid` routes, the energy adds the
        time-aware separation penalty and the best path is the one with the fewest samples too close to
        another robot, then the shortest."""
        cfg = self.config
        res = world.resolution_m
        field = self.obstacle_field(world)
        ms = [points or self.points_for(world, paths) for paths in initial]
        batch = batch_points(
            initial, ms, cfg.chains, delta=cfg.delta, resolution_m=res, dtype=getattr(torch, cfg.dtype)
        )
        energy = BatchEnergy(
            batch,
            sample_layout(batch, cfg.subsamples),
            field,
            delta=cfg.delta,
            # a point counts as feasible within half the margin: the margin is a buffer against the
            # chords between points, not part of the robot; exact validation comes after
            slack_m=0.5 * cfg.margin_cells * res,
            problems=problems,
        )
        self._last_energy = energy.energy
        return Annealer(energy, cfg, resolution_m=res, budget=budget, seed=seed).run()

    def _finish_batch(
        self,
        world: PlanningWorld,
        annealed: Sequence[FloatArray | None],
        initial: Sequence[list[FloatArray]],
        problems: Sequence[PlanProblem],
        *,
        t0: float,
        iterations: int,
    ) -> list[PlanResult]:
        """Per problem, validate the annealed path and refine it where a segment fails; keep the best
        initial path instead where annealing made nothing shorter. The exact checks of the whole batch's
        annealed and initial paths are one vectorized call each (`PlanningWorld.paths_valid`); only a
        path that fails goes through `refine_path`, which validates what it returns. With `avoid` routes,
        the candidate that comes too close to another robot in the fewest time steps wins first
        (`conflicts`), the shortest among those."""
        present = [a for a in annealed if a is not None]
        annealed_ok = iter(world.paths_valid(present))
        flat_initial = [p for paths in initial for p in paths]
        initial_ok = iter(world.paths_valid(flat_initial))
        out = []
        for path_a, paths, problem in zip(annealed, initial, problems, strict=True):
            info: dict[str, Any] = {"initial_length_m": min(path_length(p) for p in paths)}
            candidates = []
            if path_a is not None:
                refined = drop_duplicates(path_a) if next(annealed_ok) else refine_path(world, path_a)
                if refined is not None:
                    candidates.append(("annealed", refined))
            candidates += [("initial", p) for p in paths if next(initial_ok)]
            if not candidates:
                out.append(finish(world, path_a, t0=t0, iterations=iterations, **info))
                continue
            if problem.avoid:
                near = {
                    id(p): conflicts(p, problem.avoid, speed_mps=problem.speed_mps) for _, p in candidates
                }
                source, path = min(candidates, key=lambda kv: (near[id(kv[1])], path_length(kv[1])))
                info["separation_conflicts"] = near[id(path)]
            else:
                source, path = min(candidates, key=lambda kv: path_length(kv[1]))
            info["source"] = source
            # every candidate was validated above (or by refine_path): no second check of the same array
            out.append(finish_validated(path, t0=t0, iterations=iterations, **info))
        return out
