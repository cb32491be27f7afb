"""`apf`, the "safety field" baseline: an artificial potential field planner (Khatib 1986) with the
classic local-minimum handling: random-walk escapes (Barraquand & Latombe's randomized potential planner)
and, optionally, filling each local minimum found with a repulsive bump (the "virtual obstacle" idea), so
that descent does not fall straight back into it.

Potential, in cell units (lengths divided by the map resolution, so the tuning is scale-free):
- attractive towards the goal g: U_att = ½ζ·ρ² for ρ = |p − g| ≤ ρ*, conic ρ*ζ·ρ − ½ζ·ρ*² beyond;
- repulsive from the obstacles: U_rep = ½η·(1/D − 1/d0)² for a clearance D ≤ d0, else 0, where D is the
  distance from p to the nearest blocked cell (or extra obstacle, rasterised; outside the map counts as
  blocked) minus the robot radius. D comes from a signed distance transform of the blocked cells at the
  grid resolution, sampled at the cell centres and bilinearly interpolated, with its gradient;
- one bump A·exp(−|p − m|² / 2σ²) per local minimum m found (with `fill_minima`).

Search: steepest descent with a fixed step length (`step_cells`) along −∇U; every step is checked with the
exact validators (through `clearance.FastValidator`), and a step that would hit an obstacle counts as
stuck. When the potential stops falling (`stall_steps` steps without a new minimum) the planner is in a
local minimum: it fills it, takes a random walk (seeded: a seed gives the same path), then descends again.
It stops on reaching the goal (or seeing it, free, within `snap_cells`), or when the step budget is spent
(NO_PATH). The trajectory is then thinned greedily (`_thin`), keeping only the points needed for every
segment to pass the exact validation, and the path goes through `finish()` like every planner's.
"""

from __future__ import annotations

import logging
import math
import time
import weakref
from dataclasses import dataclass, replace
from typing import Any, ClassVar, Literal

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from edge_server.planning.base import (
    PlanBudget,
    PlanFailure,
    PlanProblem,
    PlanResult,
    SequentialPlanner,
    finish,
    register,
)
from edge_server.planning.clearance import FastValidator
from edge_server.planning.world import PlanningWorld
from shared.geometry import ObstacleSet

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]

_CHECK_EVERY = 64  # steps between polls of the deadline and the cancel check


@dataclass(frozen=True)
class APFConfig:
    """Tuning of the potential field planner. Lengths in cells are multiplied by the map resolution."""

    step_cells: float = 0.25  # fixed descent (and random-walk) step
    attract_gain: float = 1.0  # ζ
    quadratic_radius_cells: float = 2.0  # ρ*: quadratic attraction within, conic beyond
    repulse_gain: float = 1.0  # η
    influence_cells: float = 1.0  # d0: obstacles farther than this (clearance) do not repel
    min_clearance_cells: float = 0.02  # D is clamped to this in the repulsive gradient (no 1/0)
    iterations_per_scale: int = 2000  # default step budget per 32 cells of the map's longer side
    stall_steps: int = 10  # steps without a new potential minimum that count as a local minimum
    walk_steps: int = 20  # first random walk; it doubles with every escape, up to max_walk_steps
    max_walk_steps: int = 40
    fill_minima: bool = True  # raise a bump at each local minimum found, so descent does not fall back
    bump_sigma_cells: float = 1.0  # width σ of a bump A·exp(−|p − m|² / 2σ²)
    bump_height: float = 2.0  # A, in units of ζ·ρ*·σ (the conic attraction's drop over σ)
    snap_cells: float = 2.0  # connect straight to the goal once it is this close and visible
    thinning: Literal["farthest", "first_blocked"] = "farthest"  # see `_thin`
    thin_window: int = 256  # trajectory points checked per batched segment validation


@dataclass(frozen=True)
class _Field:
    """The clearance field of one world, in cell units on the padded cell-centre lattice.

    clearance: (H + 2, W + 2) signed distance to the blocked area minus the robot radius, in cells;
    grad_row, grad_col: its derivatives along rows (y) and columns (x). Index (i, j) is the centre of
    cell (col, row) = (j − 1, i − 1), i.e. the point (j − 0.5, i − 0.5) in cell units from the origin.
    """

    clearance: FloatArray
    grad_row: FloatArray
    grad_col: FloatArray

    def sample(self, x: float, y: float) -> tuple[float, float, float]:
        """(D, ∂D/∂x, ∂D/∂y) at the point (x, y) in cell units, bilinearly interpolated (clamped at the
        padded border)."""
        h, w = self.clearance.shape
        u = min(max(x + 0.5, 0.0), w - 1.000001)
        v = min(max(y + 0.5, 0.0), h - 1.000001)
        j, i = int(u), int(v)
        fu, fv = u - j, v - i
        weights = ((1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv)
        cells = ((i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1))
        d, dx, dy = 0.0, 0.0, 0.0
        for wk, (ik, jk) in zip(weights, cells, strict=True):
            d += wk * self.clearance.item(ik, jk)
            dx += wk * self.grad_col.item(ik, jk)
            dy += wk * self.grad_row.item(ik, jk)
        return d, dx, dy


def clearance_field(world: PlanningWorld) -> _Field:
    """The signed clearance field of `world` (see `_Field`): positive in free space, negative inside.

    The distance of a cell centre to the blocked area is the exact distance to the nearest blocked cell's
    square (found by the Euclidean feature transform), so it is 0.5 cell next to a wall and √½ next to a
    corner; inside, minus the distance to the nearest free square.
    """
    blocked = world.blocked.copy()
    if world.extra_obstacles:
        centres = world.cell_centres().reshape(-1, 2)
        blocked |= ObstacleSet(world.extra_obstacles).contains_any(centres).reshape(blocked.shape)
    padded = np.pad(blocked, 1, constant_values=True)  # outside the map is blocked
    h, w = padded.shape
    rows, cols = np.mgrid[0:h, 0:w].astype(float)

    def dist_to_squares(target: npt.NDArray[np.bool_]) -> FloatArray:
        """(h, w) distance in cells from each centre to the nearest `target` cell's unit square."""
        if not target.any():
            return np.full(target.shape, float(h + w))
        _, (ir, ic) = ndimage.distance_transform_edt(~target, return_indices=True)
        dr = np.maximum(np.abs(rows - ir) - 0.5, 0.0)
        dc = np.maximum(np.abs(cols - ic) - 0.5, 0.0)
        return np.asarray(np.hypot(dr, dc), dtype=float)

    sdf = np.where(padded, -dist_to_squares(~padded), dist_to_squares(padded))
    clearance = sdf - world.robot_radius_m / world.resolution_m
    grad_row, grad_col = np.gradient(clearance)
    return _Field(clearance, np.asarray(grad_row, dtype=float), np.asarray(grad_col, dtype=float))


@dataclass
class _Descent:
    """One problem's descent so far, in cell units: where it is, the points it went through, the steps
    and escapes taken, the next random walk's length, the best potential of the current basin and the
    steps since, and the filled minima."""

    x: float
    y: float
    trajectory: list[tuple[float, float]]
    walk: int
    bumps: list[tuple[float, float]]
    steps: int = 0
    escapes: int = 0
    best_u: float = math.inf
    since_best: int = 0


@register("apf")
class PotentialFieldPlanner(SequentialPlanner):
    """Artificial potential field planner; deterministic for a seed.

    Budget: `max_iterations` descent and random-walk steps (default `iterations_per_scale` per 32 cells of
    the map's longer side), an optional wall-time budget (TIMEOUT) and the cancel check (CANCELLED).
    Result info: steps, escapes (random walks taken), trajectory_points (before thinning).
    """

    name: ClassVar[str] = "apf"

    def __init__(self, config: APFConfig | None = None, **overrides: Any) -> None:
        self.config = replace(config or APFConfig(), **overrides)
        if self.config.thinning not in ("farthest", "first_blocked"):
            raise ValueError(f"thinning must be 'farthest' or 'first_blocked', got {self.config.thinning!r}")
        self._prepared: weakref.WeakKeyDictionary[PlanningWorld, tuple[_Field, FastValidator]] = (
            weakref.WeakKeyDictionary()
        )

    def _prepare(self, world: PlanningWorld) -> tuple[_Field, FastValidator]:
        """The world's potential field and validator front end, built once per world."""
        prepared = self._prepared.get(world)
        if prepared is None:
            prepared = self._prepared[world] = (clearance_field(world), FastValidator(world))
        return prepared

    def default_iterations(self, world: PlanningWorld) -> int:
        """The step budget when the budget gives none: `iterations_per_scale` × (longer side / 32 cells)."""
        scale = max(1.0, max(world.blocked.shape) / 32)
        return int(self.config.iterations_per_scale * scale)

    def _gradient(
        self, field: _Field, x: float, y: float, gx: float, gy: float, bumps: list[tuple[float, float]]
    ) -> tuple[float, float, float]:
        """(U, ∂U/∂x, ∂U/∂y) of the total potential at (x, y); the goal at (gx, gy), the filled minima at
        `bumps`; cell units."""
        cfg = self.config
        dx, dy = x - gx, y - gy
        rho = math.hypot(dx, dy)
        zeta, rho_q = cfg.attract_gain, cfg.quadratic_radius_cells
        if rho <= rho_q:  # U_att = ½ζρ²
            u = 0.5 * zeta * rho * rho
            ux, uy = zeta * dx, zeta * dy
        else:  # U_att = ρ*ζρ − ½ζρ*²
            u = rho_q * zeta * rho - 0.5 * zeta * rho_q * rho_q
            ux, uy = rho_q * zeta * dx / rho, rho_q * zeta * dy / rho
        d, ddx, ddy = field.sample(x, y)
        d0 = cfg.influence_cells
        if d < d0:  # U_rep = ½η(1/D − 1/d0)², ∇U_rep = −η(1/D − 1/d0)/D² · ∇D
            dc = max(d, cfg.min_clearance_cells)
            k = cfg.repulse_gain * (1.0 / dc - 1.0 / d0)
            u += 0.5 * k * (1.0 / dc - 1.0 / d0)
            ux -= k / (dc * dc) * ddx
            uy -= k / (dc * dc) * ddy
        if bumps:
            sigma = cfg.bump_sigma_cells
            height = cfg.bump_height * zeta * rho_q * sigma
            for mx, my in bumps:
                ex, ey = x - mx, y - my
                r2 = ex * ex + ey * ey
                if r2 < 16 * sigma * sigma:  # beyond 4σ a bump is flat (< 4e-4 of its height)
                    b = height * math.exp(-0.5 * r2 / (sigma * sigma))
                    u += b
                    ux -= b * ex / (sigma * sigma)
                    uy -= b * ey / (sigma * sigma)
        return u, ux, uy

    def plan_one(
        self, world: PlanningWorld, problem: PlanProblem, *, budget: PlanBudget, seed: int, t0: float
    ) -> PlanResult:
        res, (ox, oy) = world.resolution_m, world.origin
        x, y = (problem.start[0] - ox) / res, (problem.start[1] - oy) / res
        goal = (problem.goal[0] - ox) / res, (problem.goal[1] - oy) / res
        max_steps = budget.max_iterations or self.default_iterations(world)
        deadline = budget.deadline(t0)
        rng = np.random.default_rng(seed)
        state = _Descent(x, y, [(x, y)], walk=self.config.walk_steps, bumps=[])
        reached, failure = self._descend(world, state, goal, rng, max_steps, budget, deadline)
        info: dict[str, Any] = {
            "steps": state.steps,
            "escapes": state.escapes,
            "trajectory_points": len(state.trajectory),
        }
        if not reached:
            if failure is PlanFailure.NO_PATH:
                info["reason"] = "stuck in a local minimum within the step budget"
            info["final_distance_m"] = math.hypot(state.x - goal[0], state.y - goal[1]) * res
            return PlanResult.failed(failure, time_s=time.perf_counter() - t0, iterations=state.steps, **info)
        path_m = np.asarray(state.trajectory, dtype=float) * res + world.origin
        path_m[0] = problem.start  # exact endpoints (no round trip through cell units)
        path_m = np.vstack([path_m, np.asarray(problem.goal, dtype=float)[None]])
        waypoints = self._thin(world, path_m)
        if waypoints is None:
            info["reason"] = "the descent trajectory has a segment that fails exact validation"
            return PlanResult.failed(
                PlanFailure.INVALID_PATH, time_s=time.perf_counter() - t0, iterations=state.steps, **info
            )
        return finish(world, waypoints, t0=t0, iterations=state.steps, **info)

    def _descend(
        self,
        world: PlanningWorld,
        state: _Descent,
        goal: tuple[float, float],
        rng: np.random.Generator,
        max_steps: int,
        budget: PlanBudget,
        deadline: float | None,
    ) -> tuple[bool, PlanFailure]:
        """Descend the potential from `state` towards `goal` (cell units), escaping local minima by random
        walks, until the goal is in reach or the steps run out; returns whether it reached the goal and
        else why not (NO_PATH, CANCELLED or TIMEOUT)."""
        cfg = self.config
        field, fast = self._prepare(world)
        gx, gy = goal
        step = cfg.step_cells
        while state.steps < max_steps:
            if state.steps % _CHECK_EVERY == 0:
                if budget.cancelled():
                    return False, PlanFailure.CANCELLED
                if deadline is not None and time.perf_counter() > deadline:
                    return False, PlanFailure.TIMEOUT
            x, y = state.x, state.y
            rho = math.hypot(x - gx, y - gy)
            if rho <= step or (rho <= cfg.snap_cells and self._visible(fast, (x, y), (gx, gy))):
                return True, PlanFailure.NO_PATH
            u, ux, uy = self._gradient(field, x, y, gx, gy, state.bumps)
            norm = math.hypot(ux, uy)
            if u < state.best_u - 1e-3 * step:
                state.best_u, state.since_best = u, 0
            else:
                state.since_best += 1
            if state.since_best >= cfg.stall_steps or norm < 1e-12:
                # a local minimum: fill it (optionally), random walk, then descend again from wherever
                # the walk ends (best_u is reset: the next basin is judged on its own)
                if cfg.fill_minima:
                    state.bumps.append((x, y))
                walked = self._random_walk(
                    fast, field, state.trajectory, rng, state.walk, state.steps, max_steps
                )
                state.steps, (state.x, state.y) = walked
                state.escapes += 1
                state.walk = min(2 * state.walk, cfg.max_walk_steps)
                state.best_u, state.since_best = math.inf, 0
                continue
            nx, ny = x - step * ux / norm, y - step * uy / norm
            if not self._step_free(fast, field, (x, y), (nx, ny)):
                state.since_best = cfg.stall_steps  # the step would hit an obstacle: treat as stuck
                continue
            state.x, state.y = nx, ny
            state.trajectory.append((nx, ny))
            state.steps += 1
        return False, PlanFailure.NO_PATH

    @staticmethod
    def _visible(fast: FastValidator, p: tuple[float, float], q: tuple[float, float]) -> bool:
        """The segment p-q (cell units) passes the exact validation."""
        res, (ox, oy) = fast.res, fast.world.origin
        return fast.segment_free(ox + p[0] * res, oy + p[1] * res, ox + q[0] * res, oy + q[1] * res)

    def _step_free(
        self, fast: FastValidator, field: _Field, p: tuple[float, float], q: tuple[float, float]
    ) -> bool:
        """The step p -> q (cell units) may be taken: it ends at a positive field clearance and passes the
        exact segment validation."""
        return field.sample(*q)[0] > 0.0 and self._visible(fast, p, q)

    def _random_walk(
        self,
        fast: FastValidator,
        field: _Field,
        trajectory: list[tuple[float, float]],
        rng: np.random.Generator,
        n: int,
        steps: int,
        max_steps: int,
    ) -> tuple[int, tuple[float, float]]:
        """Take up to `n` random steps of `step_cells` (each one free, see `_step_free`), appending them to
        `trajectory`; returns the step count so far and the end point (cell units)."""
        step = self.config.step_cells
        x, y = trajectory[-1]
        for _ in range(n):
            if steps >= max_steps:
                break
            steps += 1
            for angle in rng.uniform(0.0, 2 * math.pi, size=8):
                nx, ny = x + step * math.cos(angle), y + step * math.sin(angle)
                if self._step_free(fast, field, (x, y), (nx, ny)):
                    x, y = nx, ny
                    trajectory.append((x, y))
                    break
        return steps, (x, y)

    def _thin(self, world: PlanningWorld, path_m: FloatArray) -> FloatArray | None:
        """(K, 2) the points of `path_m` (N, 2) kept by the greedy thinning (first and last included).

        From each kept point, the next one kept is ("farthest") the farthest of the next `thin_window`
        trajectory points that it reaches by a valid segment, or ("first_blocked") the one before the first
        it cannot reach. None when two consecutive trajectory points are not joined by a valid segment.
        """
        n = len(path_m)
        window = max(2, self.config.thin_window)
        farthest = self.config.thinning == "farthest"
        kept = [0]
        anchor, scan = 0, 0
        while True:
            hi = min(n - 1, scan + window)
            js = np.arange(scan + 1, hi + 1)
            ok = world.segments_free(np.broadcast_to(path_m[anchor], (len(js), 2)), path_m[js])
            if farthest:
                reach = np.flatnonzero(ok)
                if len(reach) == 0:
                    if scan == anchor:
                        return None
                    anchor = scan  # the farthest reachable point of the previous window
                    kept.append(anchor)
                    continue
                scan = int(js[reach[-1]])
                if scan == n - 1:
                    kept.append(n - 1)
                    break
                if hi < n - 1 and scan == hi:  # reaches the window's end: look further
                    continue
                anchor = scan
                kept.append(anchor)
                continue
            bad = np.flatnonzero(~ok)
            if len(bad) == 0:
                if hi == n - 1:
                    kept.append(n - 1)
                    break
                scan = hi
                continue
            first_bad = int(js[bad[0]])
            if first_bad == anchor + 1:
                return None
            anchor = scan = first_bad - 1
            kept.append(anchor)
        return path_m[kept]
