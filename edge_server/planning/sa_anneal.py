"""The annealing loop over a batch's chains (`sa`'s search).

Each iteration proposes a neighbouring path for every chain, a preconditioned Langevin step: the
gradient of F preconditioned by the inverse of the length term's Hessian 2δ'A (CHOMP's covariant step),
inside a trust region of a few sigmoid temperatures, plus Gaussian noise with covariance ∝ T·A⁻¹ (a
discrete Brownian bridge). It accepts the proposal by the Metropolis rule min(1, exp(−ΔF / T)), adapts
each chain's step to its acceptance, cools T and the sigmoid temperature, ends with a noise-free
quench, and keeps, per chain, the best path (`BatchEnergy.score`). The random stream is the run's own
generator, drawn in a fixed order (the noise, then the acceptance test), so a seed gives one result.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from edge_server.planning.base import PlanBudget, PlanFailure
from edge_server.planning.sa_config import SAConfig
from edge_server.planning.sa_energy import Assessment, BatchEnergy

# the planner's logger: the loop's debug lines belong to `sa`, whose logger a user turns up
log = logging.getLogger("edge_server.planning.sa")
FloatArray = npt.NDArray[np.float64]


@dataclass
class _Chains:
    """The chains' current paths (B, C, M, 2), what the energy said of them, and their steps."""

    x: torch.Tensor
    now: Assessment
    eta: torch.Tensor  # (B, C, 1, 1) per-chain step, adapted to acceptance


@dataclass(frozen=True)
class _Proposal:
    x: torch.Tensor  # (B, C, M, 2)
    step: torch.Tensor  # (B, C, n, 2) the gradient step, and the noise added to it
    noise: torch.Tensor


class Annealer:
    """One annealing run of a batch: `run` returns per problem the best path (M_b, 2) or None, the
    iterations done and why it stopped early (PlanFailure.NONE where it did not)."""

    def __init__(
        self, energy: BatchEnergy, cfg: SAConfig, *, resolution_m: float, budget: PlanBudget, seed: int
    ) -> None:
        self.energy, self.cfg, self.res, self.budget = energy, cfg, resolution_m, budget
        self.gen = torch.Generator().manual_seed(seed)
        self.iterations = cfg.iterations if budget.max_iterations is None else budget.max_iterations
        self.deadline = budget.deadline(time.perf_counter())
        self.quench = int(cfg.quench_fraction * self.iterations)
        self.t_s0 = cfg.sigmoid_t_start_cells * resolution_m
        self.t_s1 = cfg.sigmoid_t_end_cells * resolution_m
        self.scale = 1.0 / (2 * energy.points.delta_l[..., None, None])  # the inverse of the Hessian's 2δ'

    def run(self) -> tuple[list[FloatArray | None], int, PlanFailure]:
        cfg, energy = self.cfg, self.energy
        x = energy.points.x
        b, c, _ = energy.points.shape
        t_sig = self.t_s0
        chains = _Chains(x, energy.assess(x, t_sig), torch.full((b, c, 1, 1), cfg.step, dtype=x.dtype))
        best = energy.score(chains.now.length, chains.now.bad, chains.now.near)
        best_x = x.clone()
        done = 0
        stop = PlanFailure.NONE
        for k in range(self.iterations):
            stop = self._interrupted()
            if stop is not PlanFailure.NONE:
                break
            t_sig_new, t_acc = self._temperatures(k)
            if t_sig_new != t_sig:  # the landscape changed: re-evaluate the current paths on it
                t_sig = t_sig_new
                chains.now = energy.assess(chains.x, t_sig)
            proposal = self._propose(chains, t_sig, t_acc)
            new = energy.assess(proposal.x, t_sig)
            accept = self._metropolis(new.f, chains.now.f, t_acc)
            if log.isEnabledFor(logging.DEBUG) and k % 25 == 0:
                _log_iteration(k, t_sig, t_acc, accept, proposal, chains.now.f, new.f)
            self._move(chains, accept, proposal.x, new)
            # keep the shortest path with every point outside the obstacles (and, with `avoid`, the
            # fewest samples too close to another robot)
            score = energy.score(chains.now.length, chains.now.bad, chains.now.near)
            better = score < best
            best = torch.where(better, score, best)
            best_x = torch.where(better[..., None, None], chains.x, best_x)
            done = k + 1
        if stop is PlanFailure.CANCELLED:
            return [None] * len(energy.points.ms), done, stop
        return _chosen(best, best_x, energy.points.ms), done, stop

    def _interrupted(self) -> PlanFailure:
        """CANCELLED or TIMEOUT where the run has to stop before the next iteration, else NONE."""
        if self.budget.cancelled():
            return PlanFailure.CANCELLED
        waited = self.budget.waited_s()  # blocked for the caller's urgent work: not this plan's time
        if self.deadline is not None:
            self.deadline += waited
        if self.deadline is not None and time.perf_counter() > self.deadline:
            return PlanFailure.TIMEOUT
        return PlanFailure.NONE

    def _temperatures(self, k: int) -> tuple[float, float]:
        """Iteration k's sigmoid temperature and acceptance temperature (0 in the quench)."""
        cfg = self.cfg
        frac = k / max(1, self.iterations - 1)
        # the sigmoid temperature cools in `sigmoid_levels` steps: the current paths' energy has to be
        # recomputed only when the landscape changes
        level = min(cfg.sigmoid_levels - 1, int(frac * cfg.sigmoid_levels))
        t_sig = self.t_s0 * (self.t_s1 / self.t_s0) ** (level / max(1, cfg.sigmoid_levels - 1))
        t_acc = cfg.accept_t_start * (cfg.accept_t_end / cfg.accept_t_start) ** frac
        if k >= self.iterations - self.quench:  # quench: no noise, downhill only, so every point settles
            t_acc = 0.0  # where the penalty balances the pull of the path, just outside the boundary
        return t_sig, t_acc

    def _propose(self, chains: _Chains, t_sig: float, t_acc: float) -> _Proposal:
        """The preconditioned Langevin proposal: a step along −A⁻¹∇F (scaled by the Hessian 2δ'A of
        F_l) plus noise with covariance 2·η·T·(2δ'A)⁻¹, so proposals are as wide as the temperature
        allows."""
        cfg, eta = self.cfg, chains.eta
        step = -eta * self.scale * self.energy.points.precondition(chains.now.g)
        # trust region: no point moves more than a few soft-boundary widths (else a sharp penalty's
        # steep gradient overshoots and the proposal is always rejected); the whole step is scaled,
        # which keeps it a descent direction
        limit = min(cfg.max_move_cells * self.res, cfg.trust_sigmoids * t_sig)
        sq = step[..., 0] * step[..., 0] + step[..., 1] * step[..., 1]  # (B, C, n)
        longest = sq.amax(-1).sqrt_()[..., None, None].clamp(min=1e-12)
        step = step * torch.clamp(limit / longest, max=1.0)
        proposal = chains.x.clone()  # the end points stay where x has them
        if t_acc > 0:
            b, c, n, _ = step.shape
            w = torch.randn(b, c, n + 1, 2, generator=self.gen, dtype=self.energy.points.x.dtype)
            noise = cfg.noise_gain * torch.sqrt(2 * eta * t_acc * self.scale) * self.energy.points.bridge(w)
            proposal[:, :, 1:-1] += step + noise
        else:  # the quench: downhill steps only
            noise = torch.zeros_like(step)
            proposal[:, :, 1:-1] += step
        return _Proposal(proposal, step, noise)

    def _metropolis(self, f_new: torch.Tensor, f: torch.Tensor, t_acc: float) -> torch.Tensor:
        """(B, C) which proposals pass: a worse path with probability exp(−ΔF / T); downhill only at
        T = 0."""
        if t_acc > 0:
            b, c, _ = self.energy.points.shape
            u = torch.rand(b, c, generator=self.gen, dtype=self.energy.points.x.dtype)
            return u < torch.exp(-(f_new - f) / t_acc)
        return f_new <= f

    def _move(self, chains: _Chains, accept: torch.Tensor, proposal: torch.Tensor, new: Assessment) -> None:
        """Take the accepted proposals; a chain whose proposals are rejected takes shorter steps, one
        whose proposals pass longer."""
        cfg, now = self.cfg, chains.now
        chains.eta = torch.where(accept[..., None, None], chains.eta * 1.2, chains.eta * 0.7).clamp(
            cfg.step * 1e-3, cfg.step * 4
        )
        chains.x = torch.where(accept[..., None, None], proposal, chains.x)
        chains.now = Assessment(
            f=torch.where(accept, new.f, now.f),
            g=torch.where(accept[..., None, None], new.g, now.g),
            bad=torch.where(accept, new.bad, now.bad),
            near=now.near if self.energy.avoid is None else torch.where(accept, new.near, now.near),
            length=torch.where(accept, new.length, now.length),
        )


def _log_iteration(
    k: int,
    t_sig: float,
    t_acc: float,
    accept: torch.Tensor,
    proposal: _Proposal,
    f: torch.Tensor,
    f_new: torch.Tensor,
) -> None:
    log.debug(
        "it %d T_sig %.3g T_acc %.3g accept %.2f |step| %.3g |noise| %.3g F %.4g dF %.3g",
        k,
        t_sig,
        t_acc,
        float(accept.float().mean()),
        float(proposal.step.norm(dim=-1).mean()),
        float(proposal.noise.norm(dim=-1).mean()),
        float(f.mean()),
        float((f_new - f).mean()),
    )


def _chosen(best: torch.Tensor, best_x: torch.Tensor, ms: tuple[int, ...]) -> list[FloatArray | None]:
    """Per problem, its best chain's path (M_b, 2), None where no chain found a feasible one."""
    pick = best.argmin(1)
    chosen: list[FloatArray | None] = []
    for j, m in enumerate(ms):
        if math.isfinite(float(best[j, pick[j]])):
            chosen.append(best_x[j, pick[j], :m].double().numpy())
        else:
            chosen.append(None)
    return chosen
