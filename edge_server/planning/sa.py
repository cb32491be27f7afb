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

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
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
from edge_server.planning.penalty import ObstacleField
from edge_server.planning.refine import drop_duplicates, refine_path
from edge_server.planning.separation import AvoidTable, arrival_times_s, conflicts
from edge_server.planning.world import PlanningWorld

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]
_CONFLICT_M = 1e6  # a sample too close to another robot weighs more than any path length


@dataclass(frozen=True)
class SAConfig:
    """Tuning of the annealer. Lengths in cells are multiplied by the map resolution."""

    chains: int = 4
    # graph searches giving the chains' initial paths: `anyangle` (corner lattice, tautened) tracks the
    # any-angle optimum and its homotopy class; A* adds a second, different start
    initial: tuple[str, ...] = ("anyangle", "astar")
    iterations: int = 300  # when the budget sets none
    points: int = 0  # M; 0 = per problem from its initial path's length and `spacing_cells`
    spacing_cells: float = 2.0  # target distance between path points
    min_points: int = 12  # size classes: 12, 24, 48, 96
    max_points: int = 96
    delta: float = 0.05  # δ of F = δ·F_l + (1 − δ)·F_z
    step: float = 0.1  # initial preconditioned gradient step (1 = jump to the minimiser of F_l)
    max_move_cells: float = 1.0  # cap of the gradient step per point and iteration
    trust_sigmoids: float = 2.0  # ... and at most this many sigmoid temperatures
    noise_gain: float = 0.3  # Langevin noise relative to the temperature's own scale
    accept_t_start: float = 0.02  # Metropolis temperature, cooled geometrically (F_l/ℓ² ~ M − 1)
    accept_t_end: float = 1e-4
    sigmoid_t_start_cells: float = 0.5  # hidden-neuron temperature, cooled geometrically
    sigmoid_t_end_cells: float = 0.01
    margin_cells: float = 0.05  # extra inflation of the energy's obstacles beyond the robot radius
    quench_fraction: float = 0.1  # the last iterations run without noise
    subsamples: int = 2  # penalty samples inside each segment, besides its end points
    sigmoid_levels: int = 20
    bucket_cells: float = 1.0
    reach_cells: float = 2.0
    # skip the (point, obstacle) pairs whose penalty is provably at most this at the current sigmoid
    # temperature (penalty.py); None evaluates every pair within reach
    cutoff_z: float | None = 2e-4
    pair_bucket_cells: float = 0.25  # the grid the pairs are binned on
    dtype: str = "float32"


@register("sa")
class SimulatedAnnealingPlanner:
    """The method's planner; solves all problems of a call together."""

    name: ClassVar[str] = "sa"

    def __init__(self, config: SAConfig | None = None, **overrides: Any) -> None:
        self.config = replace(config or SAConfig(), **overrides)
        self._fields: dict[tuple[int, float], ObstacleField] = {}

    def _field(self, world: PlanningWorld) -> ObstacleField:
        cfg = self.config
        res = world.resolution_m
        key = (id(world), world.robot_radius_m)
        if key not in self._fields:
            # radius 0: the cells' rectangles grown by the margin stay rectangles (4 hidden neurons each);
            # a radius rounds the corners, approximated by one chamfer per corner (8 neurons)
            step = math.pi / 2 if world.robot_radius_m == 0 else math.pi / 4
            polys = world.convex_obstacles(
                inflate_m=world.robot_radius_m + cfg.margin_cells * res, corner_step_rad=step
            )
            self._fields = {
                key: ObstacleField(
                    polys,
                    world.bounds,
                    bucket_m=cfg.bucket_cells * res,
                    reach_m=cfg.reach_cells * res + world.robot_radius_m,
                    dtype=getattr(torch, cfg.dtype),
                    cutoff_z=cfg.cutoff_z,
                    pair_bucket_m=cfg.pair_bucket_cells * res,
                )
            }
        return self._fields[key]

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
        results: list[PlanResult | None] = [None] * len(problems)
        todo = []
        for i, problem in enumerate(problems):
            bad = check_endpoints(world, problem)
            if bad:
                results[i] = PlanResult.failed(bad, time_s=time.perf_counter() - t0)
            else:
                todo.append(i)
        budget.waited_s()  # the caller's urgent work first (also between the phases below)
        initial = self._initial_paths(world, [problems[i] for i in todo])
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
            best, iterations, stop = self._anneal(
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

    def _initial_paths(self, world: PlanningWorld, problems: Sequence[PlanProblem]) -> list[list[FloatArray]]:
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
    def _points_for(self, world: PlanningWorld, paths: list[FloatArray]) -> int:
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
    def _anneal(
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
        dtype = getattr(torch, cfg.dtype)
        gen = torch.Generator().manual_seed(seed)
        field = self._field(world)
        ms = [points or self._points_for(world, paths) for paths in initial]
        m = max(ms)
        n = m - 2  # free interior points of the longest path
        b, c = len(initial), cfg.chains
        starts = np.empty((b, c, m, 2))
        for i, paths in enumerate(initial):
            for j in range(c):
                starts[i, j, : ms[i]] = _resample(paths[j % len(paths)], ms[i])
                starts[i, j, ms[i] :] = starts[i, j, ms[i] - 1]
        x = torch.as_tensor(starts, dtype=dtype)  # (B, C, M, 2)
        m_b = torch.tensor(ms)
        n_b = m_b - 2  # (B,) interior points per problem
        straight = torch.linalg.norm(x[:, 0, -1] - x[:, 0, 0], dim=-1).clamp(min=res)  # (B,)
        seg_ref = straight / (m_b - 1).to(dtype)
        delta_l = (cfg.delta / seg_ref**2)[:, None]  # (B, 1): δ scaled by 1/ℓ²
        # interior point i (1 ≤ i ≤ n_b) of problem b; the rest (padding) never moves
        pos = torch.arange(1, n + 1)
        live = (pos[None] <= n_b[:, None])[:, None, :, None]  # (B, 1, n, 1)
        live_f = live.to(dtype)
        # the steps are preconditioned by A⁻¹, A the second-difference matrix of the n_b interior points:
        # (A⁻¹)_ij = min(i, j) − i·j/(n_b + 1), the covariance of a discrete Brownian bridge, so A⁻¹g is
        # two running sums and a dot product, and noise of covariance A⁻¹ is a bridge of Gaussian steps
        lam = (pos[None].to(dtype) / (n_b[:, None] + 1).to(dtype))[:, None, :, None] * live_f  # (B, 1, n, 1)
        pos_w = pos.to(dtype)[:, None]  # (n, 1)
        uniform = min(ms) == m
        end_index = n_b.view(b, 1, 1, 1).expand(b, c, 1, 2)  # where W_{n_b + 1} sits in the running sum

        mask = None if uniform else live_f

        def precondition(g: torch.Tensor) -> torch.Tensor:
            return _solve_second_difference(g, lam, pos_w, mask)

        def bridge(w: torch.Tensor) -> torch.Tensor:
            return _bridge(w, lam, None if uniform else end_index, mask)

        iterations = cfg.iterations if budget.max_iterations is None else budget.max_iterations
        deadline = budget.deadline(time.perf_counter())

        # a point counts as feasible within half the margin: the margin is a buffer against the chords
        # between points, not part of the robot; exact validation comes after
        slack = 0.5 * cfg.margin_cells * res
        quench = int(cfg.quench_fraction * iterations)
        infeasible = [torch.zeros(b, c, dtype=torch.bool)]  # (B, C) of the last energy call

        # the penalty is evaluated at the path points and at `subsamples` points along each segment
        # (weights w of the segment's two ends), so the energy also sees a chord clipping a corner
        q = cfg.subsamples
        tq = torch.arange(q + 1, dtype=dtype)[: q + 1] / (q + 1)  # 0 (the point itself), 1/(q+1), ...
        # a sample at a + t·(b − a) passes (1 − t) of its gradient to a and t to b: (q+1, 2) weights
        spread = torch.stack([1 - tq, tq], -1)
        # the samples of a problem's real segments (0 .. M_b − 2), flat over (B, C, M−1, q+1); the
        # padding's zero-length segments at the goal have none
        real = torch.arange(m - 1)[None] <= (m_b - 2)[:, None]  # (B, M−1)
        sample_mask = real[:, None, :, None].expand(b, c, m - 1, q + 1)
        keep = None if uniform else sample_mask.flatten().nonzero().squeeze(1)

        def samples(xs: torch.Tensor) -> torch.Tensor:
            """(B, C, M−1, q+1, 2): each segment's start and its q interior sample points."""
            a, d = xs[:, :, :-1, None], (xs[:, :, 1:] - xs[:, :, :-1])[:, :, :, None]
            return a + tq[:, None] * d

        def evaluate(pts: torch.Tensor, t_sig: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            """The field's penalty, gradient and hard test at the real samples of `pts`, zero elsewhere."""
            if keep is None or pts.shape[:2] != (b, c):
                z, gz, inside = field.evaluate(pts, t_sig, slack_m=slack)
                assert gz is not None
                return z, gz, inside
            zk, gk, ik = field.evaluate(pts.reshape(-1, 2).index_select(0, keep), t_sig, slack_m=slack)
            assert gk is not None
            z = pts.new_zeros(pts.shape[:-1]).view(-1).index_copy_(0, keep, zk).view(pts.shape[:-1])
            gz = pts.new_zeros(pts.shape).view(-1, 2).index_copy_(0, keep, gk).view(pts.shape)
            inside = torch.zeros(pts.shape[:-1], dtype=torch.bool).view(-1).index_copy_(0, keep, ik)
            return z, gz, inside.view(pts.shape[:-1])

        # other robots' routes (separation.py), only where a problem of the batch has some: zero cost else
        avoid = None
        if problems is not None and any(p.avoid for p in problems):
            avoid = AvoidTable([p.avoid for p in problems], dtype=dtype)
            speed = torch.tensor([p.speed_mps for p in problems], dtype=dtype)[:, None]  # (B, 1)
        close = [torch.zeros(b, c, dtype=torch.int64)]  # (B, C) samples too close to another robot

        def separation(
            xs: torch.Tensor, pts: torch.Tensor, t_sig: float
        ) -> tuple[torch.Tensor, torch.Tensor]:
            """The separation penalty of the samples `pts` (B, C, M−1, q+1, 2) of the paths `xs`: (B, C)
            and its gradient with respect to the samples; a sample's time is the arrival time at its
            segment's start plus its share of the segment's (held constant for the gradient)."""
            assert avoid is not None
            t = arrival_times_s(xs, speed)  # (B, C, M)
            ts = t[:, :, :-1, None] + tq * (t[:, :, 1:] - t[:, :, :-1])[..., None]  # (B, C, M−1, q+1)
            pen, grad, near = avoid.penalty(pts.reshape(b, -1, 2), ts.reshape(b, -1), t_sig)
            pen, near, grad = pen.view(ts.shape), near.view(ts.shape), grad.view(pts.shape)
            if not uniform:  # the padding's samples wait on the goal: no penalty
                pen, near = pen * sample_mask, near & sample_mask
                grad = grad * sample_mask[..., None]
            pen[:, :, 0, 0] = 0.0  # the start is fixed
            close[0] = near.flatten(2).sum(-1)
            return pen.sum((-1, -2)), grad

        # the same samples laid out compactly, for the batch's own (B, C) paths without `avoid`: the S real
        # segments flat over (B, C, M−1), each with its q + 1 samples; the penalty's gradient goes onto the
        # segment's two ends in one small matrix product, and only then into the padded layout
        bc = b * c
        lengths = [torch.zeros(b, c, dtype=dtype)]  # (B, C) true length Σ L_i of the last energy call's paths
        seg_real = real[:, None, :].expand(b, c, m - 1).flatten().nonzero().squeeze(1)  # (S,)
        seg_start = seg_real + seg_real // (m - 1)  # the flat (B·C·M) index of each segment's first point
        first_seg = (seg_real % (m - 1) == 0).nonzero().squeeze(1)  # each chain's first segment, in S
        t_inner = [float(t) for t in tq[1:]]  # the interior samples' positions along the segment

        def energy_compact(xs: torch.Tensor, t_sig: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            """`energy` for the batch's (B, C) paths without `avoid`, on the compact samples, laid out
            coordinate-major ((q+1, S) per coordinate) so that every op runs on contiguous vectors."""
            seg = xs[:, :, 1:] - xs[:, :, :-1]
            sx, sy = seg[..., 0], seg[..., 1]
            seg_sq = sx * sx + sy * sy  # (B, C, M−1)
            f_l = seg_sq.sum(-1)
            lengths[0] = seg_sq.sqrt_().sum(-1)
            flat_x, flat_y = xs.reshape(-1, 2).unbind(1)
            ax, ay = flat_x.index_select(0, seg_start), flat_y.index_select(0, seg_start)  # (S,)
            dx, dy = sx.reshape(-1).index_select(0, seg_real), sy.reshape(-1).index_select(0, seg_real)
            px = torch.stack([ax, *(torch.add(ax, dx, alpha=t) for t in t_inner)])  # (q+1, S)
            py = torch.stack([ay, *(torch.add(ay, dy, alpha=t) for t in t_inner)])
            z, gx, gy, inside = field.evaluate_xy(px.view(-1), py.view(-1), t_sig, slack_m=slack)
            z, gx, gy = z.view(q + 1, -1), gx.view(q + 1, -1), gy.view(q + 1, -1)
            z[0].index_fill_(0, first_seg, 0.0)  # the start is fixed
            bad_seg = inside.view(q + 1, -1).any(0)
            # onto each segment's end (Σ t·g over its samples) and start (the rest): (4, S) rows
            # [start x, start y, end x, end y]
            ex, ey = torch.zeros_like(ax), torch.zeros_like(ay)
            for j, t in enumerate(t_inner):
                ex.add_(gx[j + 1], alpha=t)
                ey.add_(gy[j + 1], alpha=t)
            g_seg = torch.stack([gx.sum(0).sub_(ex), gy.sum(0).sub_(ey), ex, ey])
            if uniform:
                z_seg, bad_pad, g_pad = z.sum(0), bad_seg, g_seg
            else:
                z_seg = z.new_zeros(bc * (m - 1)).index_copy_(0, seg_real, z.sum(0))
                bad_pad = torch.zeros(bc * (m - 1), dtype=torch.bool).index_copy_(0, seg_real, bad_seg)
                g_pad = g_seg.new_zeros(4, bc * (m - 1)).index_copy_(1, seg_real, g_seg)
            infeasible[0] = bad_pad.view(b, c, m - 1).any(-1)
            f = delta_l * f_l + (1 - cfg.delta) * z_seg.view(b, c, m - 1).sum(-1)
            g_pad = g_pad.view(4, b, c, m - 1)
            gzp = (g_pad[:2, :, :, 1:] + g_pad[2:, :, :, :-1]).permute(1, 2, 3, 0)  # interior points
            g_l = 2 * (seg[:, :, :-1] - seg[:, :, 1:])
            if not uniform:
                g_l, gzp = g_l * live_f, gzp * live_f
            return f, delta_l[..., None, None] * g_l, (1 - cfg.delta) * gzp

        def energy(xs: torch.Tensor, t_sig: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            """F: (B, C) and dF/dx of the interior points, (B, C, n, 2), split into the length term's and
            the penalty's parts."""
            if avoid is None and xs.shape[:2] == (b, c):
                return energy_compact(xs, t_sig)
            seg = xs[:, :, 1:] - xs[:, :, :-1]
            lengths[0] = torch.linalg.norm(seg, dim=-1).sum(-1)
            f_l = (seg**2).sum((-1, -2))
            pts = samples(xs)
            z, gz, inside = evaluate(pts, t_sig)  # (B, C, M−1, q+1), (..., 2)
            infeasible[0] = inside.flatten(2).any(-1)
            z[:, :, 0, 0] = 0.0  # the start is fixed
            f = delta_l * f_l + (1 - cfg.delta) * z.sum((-1, -2))
            if avoid is not None:  # separation, weighted as F_z: the robots' discs are obstacles in time
                f_s, g_s = separation(xs, pts, t_sig)
                f = f + (1 - cfg.delta) * f_s
                gz = gz + g_s
            # onto each segment's start and end: (B, C, M−1, 2 (x, y), 2 (start, end))
            g_ends = gz.transpose(-1, -2) @ spread
            gzp = g_ends[:, :, 1:, :, 0] + g_ends[:, :, :-1, :, 1]  # interior points
            g_l = 2 * (seg[:, :, :-1] - seg[:, :, 1:])  # d Σ L² / d x_i = 2(2x_i − x_{i−1} − x_{i+1})
            if not uniform and xs.shape[:2] == (b, c):  # the goal of a short path and its padding are fixed
                g_l, gzp = g_l * live_f, gzp * live_f
            return f, delta_l[..., None, None] * g_l, (1 - cfg.delta) * gzp

        t_s0, t_s1 = cfg.sigmoid_t_start_cells * res, cfg.sigmoid_t_end_cells * res

        def score_of(length: torch.Tensor, bad: torch.Tensor, near: torch.Tensor) -> torch.Tensor:
            """(B, C) what the best path minimises: the true length (`length`, from the energy call), inf
            where `bad` (a point inside an obstacle), and with `avoid` first the number of samples too close
            to another robot (each counts more than any length)."""
            feasible = torch.where(bad, math.inf, length.double())
            return feasible if avoid is None else feasible + _CONFLICT_M * near.double()

        def energy_grad(xs: torch.Tensor, t_sig: float) -> tuple[torch.Tensor, torch.Tensor]:
            """F and the whole dF/dx of the interior points."""
            f, g_len, g_pen = energy(xs, t_sig)
            return f, g_len + g_pen

        self._last_energy = energy  # for tests: the energy and gradient of the last run
        t_sig = t_s0
        f, g = energy_grad(x, t_sig)
        bad, near, length = infeasible[0], close[0], lengths[0]
        best = score_of(length, bad, near)
        best_x = x.clone()
        eta = torch.full((b, c, 1, 1), cfg.step, dtype=dtype)  # per-chain step, adapted to acceptance
        scale = 1.0 / (2 * delta_l[..., None, None])  # the inverse of the Hessian's scale 2δ'
        done = 0
        stop = PlanFailure.NONE
        for k in range(iterations):
            if budget.cancelled():
                stop = PlanFailure.CANCELLED
                break
            waited = budget.waited_s()  # blocked for the caller's urgent work: not this plan's time
            if deadline is not None:
                deadline += waited
            if deadline is not None and time.perf_counter() > deadline:
                stop = PlanFailure.TIMEOUT
                break
            frac = k / max(1, iterations - 1)
            # the sigmoid temperature cools in `sigmoid_levels` steps: the current paths' energy has to be
            # recomputed only when the landscape changes
            level = min(cfg.sigmoid_levels - 1, int(frac * cfg.sigmoid_levels))
            t_sig_new = t_s0 * (t_s1 / t_s0) ** (level / max(1, cfg.sigmoid_levels - 1))
            t_acc = cfg.accept_t_start * (cfg.accept_t_end / cfg.accept_t_start) ** frac
            if k >= iterations - quench:  # quench: no noise, downhill only, so every point settles where
                t_acc = 0.0  # the penalty balances the pull of the path, just outside the boundary
            if t_sig_new != t_sig:  # the landscape changed: re-evaluate the current paths on it
                t_sig = t_sig_new
                f, g = energy_grad(x, t_sig)
                bad, near, length = infeasible[0], close[0], lengths[0]
            # preconditioned Langevin proposal: step along −A⁻¹∇F (scaled by the Hessian 2δ'A of F_l) plus
            # noise with covariance 2·η·T·(2δ'A)⁻¹, so proposals are as wide as the temperature allows
            step = -eta * scale * precondition(g)
            # trust region: no point moves more than a few soft-boundary widths (else a sharp penalty's
            # steep gradient overshoots and the proposal is always rejected); the whole step is scaled,
            # which keeps it a descent direction
            limit = min(cfg.max_move_cells * res, cfg.trust_sigmoids * t_sig)
            sq = step[..., 0] * step[..., 0] + step[..., 1] * step[..., 1]  # (B, C, n)
            longest = sq.amax(-1).sqrt_()[..., None, None].clamp(min=1e-12)
            step = step * torch.clamp(limit / longest, max=1.0)
            proposal = x.clone()  # the end points stay where x has them
            if t_acc > 0:
                w = torch.randn(b, c, n + 1, 2, generator=gen, dtype=dtype)
                noise = cfg.noise_gain * torch.sqrt(2 * eta * t_acc * scale) * bridge(w)
                proposal[:, :, 1:-1] += step + noise
            else:  # the quench: downhill steps only
                noise = torch.zeros_like(step)
                proposal[:, :, 1:-1] += step
            f_new, g_new = energy_grad(proposal, t_sig)
            bad_new, near_new, length_new = infeasible[0], close[0], lengths[0]
            # Metropolis: accept a worse path with probability exp(−ΔF / T)
            if t_acc > 0:
                accept = torch.rand(b, c, generator=gen, dtype=dtype) < torch.exp(-(f_new - f) / t_acc)
            else:
                accept = f_new <= f
            if log.isEnabledFor(logging.DEBUG) and k % 25 == 0:
                log.debug(
                    "it %d T_sig %.3g T_acc %.3g accept %.2f |step| %.3g |noise| %.3g F %.4g dF %.3g",
                    k,
                    t_sig,
                    t_acc,
                    float(accept.float().mean()),
                    float(step.norm(dim=-1).mean()),
                    float(noise.norm(dim=-1).mean()),
                    float(f.mean()),
                    float((f_new - f).mean()),
                )
            # a chain whose proposals are rejected takes shorter steps, one whose proposals pass longer
            eta = torch.where(accept[..., None, None], eta * 1.2, eta * 0.7).clamp(
                cfg.step * 1e-3, cfg.step * 4
            )
            x = torch.where(accept[..., None, None], proposal, x)
            bad = torch.where(accept, bad_new, bad)
            length = torch.where(accept, length_new, length)
            if avoid is not None:
                near = torch.where(accept, near_new, near)
            f = torch.where(accept, f_new, f)
            g = torch.where(accept[..., None, None], g_new, g)
            # keep the shortest path with every point outside the obstacles (and, with `avoid`, the
            # fewest samples too close to another robot)
            score = score_of(length, bad, near)
            better = score < best
            best = torch.where(better, score, best)
            best_x = torch.where(better[..., None, None], x, best_x)
            done = k + 1
        if stop is PlanFailure.CANCELLED:
            return [None] * b, done, stop
        pick = best.argmin(1)
        chosen: list[FloatArray | None] = []
        for j in range(b):
            if math.isfinite(float(best[j, pick[j]])):
                chosen.append(best_x[j, pick[j], : ms[j]].double().numpy())
            else:
                chosen.append(None)
        return chosen, done, stop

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


def _solve_second_difference(
    g: torch.Tensor, lam: torch.Tensor, pos_w: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    """A⁻¹g for g (B, C, n, 2), A the second-difference matrix of each problem's n_b ≤ n interior points
    (g zero beyond n_b): (A⁻¹)_ij = min(i, j) − i·j/(n_b + 1), so A⁻¹g = Σ_{j ≤ i} Σ_{k ≥ j} g_k −
    i/(n_b + 1)·Σ_k k·g_k. lam: (B, 1, n, 1) i/(n_b + 1) (zero beyond n_b), pos_w: (n, 1) i; mask: (B, 1, n,
    1) 1 for i ≤ n_b, None where every n_b = n."""
    tail = g.sum(-2, keepdim=True) - g.cumsum(-2) + g  # Σ_{k ≥ j} g_k
    y = tail.cumsum(-2) - lam * (pos_w * g).sum(-2, keepdim=True)
    return y if mask is None else y * mask


def _bridge(
    w: torch.Tensor, lam: torch.Tensor, end_index: torch.Tensor | None, mask: torch.Tensor | None
) -> torch.Tensor:
    """Gaussian noise of covariance A⁻¹ (`_solve_second_difference`) from independent standard steps w
    (B, C, n + 1, 2): the discrete Brownian bridge W_i − i/(n_b + 1)·W_{n_b + 1}, W the running sum of w,
    whose covariance min(i, j) − i·j/(n_b + 1) is A⁻¹. end_index: (B, C, 1, 2) n_b, None where every
    n_b = n."""
    walk = w.cumsum(-2)
    end = walk[:, :, -1:] if end_index is None else torch.gather(walk, 2, end_index)
    y = walk[:, :, :-1] - lam * end
    return y if mask is None else y * mask


def _resample(path: FloatArray, m: int) -> FloatArray:
    """(m, 2) points equally spaced by arc length along the polyline `path` (P, 2)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    si = np.linspace(0.0, s[-1], m)
    return np.stack([np.interp(si, s, path[:, 0]), np.interp(si, s, path[:, 1])], axis=1)
