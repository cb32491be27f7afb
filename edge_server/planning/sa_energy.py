"""The annealer's energy over a batch of paths, and its analytic gradient.

F = δ'·F_l + (1 − δ)·F_z per chain: F_l = Σ L_i² over the segments (δ' = δ/ℓ², `BatchPoints.delta_l`),
F_z the penalty network's output (`penalty.ObstacleField`) summed over the samples of `SampleLayout`,
plus, for a batch with `avoid` routes, the time-aware separation penalty (`separation.AvoidTable`)
weighted as F_z. Each call also records, per chain, whether a sample lies inside an obstacle, how many
samples come too close to another robot, and the true length Σ L_i, which the annealer's acceptance and
its choice of the best path read.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch

from edge_server.planning.base import PlanProblem
from edge_server.planning.sa_batch import BatchPoints, SampleLayout
from edge_server.planning.sa_field import Field
from edge_server.planning.separation import AvoidTable, arrival_times_s

CONFLICT_M = 1e6  # a sample too close to another robot weighs more than any path length
EnergyParts = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


class Assessment(NamedTuple):
    """What one energy call says about the paths it was given, each (B, C) but the gradient."""

    f: torch.Tensor  # F
    g: torch.Tensor  # (B, C, n, 2): dF/dx of the interior points
    bad: torch.Tensor  # a sample inside an obstacle
    near: torch.Tensor  # samples too close to another robot (zero without `avoid`)
    length: torch.Tensor  # the true length Σ L_i


class BatchEnergy:
    """F and dF/dx of the batch's paths; `energy` also takes other (B', C', M, 2) paths, as tests do."""

    def __init__(
        self,
        points: BatchPoints,
        layout: SampleLayout,
        field: Field,
        *,
        delta: float,
        slack_m: float,
        problems: Sequence[PlanProblem] | None,
    ) -> None:
        b, c, _ = points.shape
        dtype = points.x.dtype
        self.points, self.layout, self.field = points, layout, field
        self.delta, self.slack_m = delta, slack_m
        # other robots' routes (separation.py), only where a problem of the batch has some: zero cost else
        self.avoid: AvoidTable | None = None
        self.speed: torch.Tensor | None = None  # (B, 1) each problem's speed, with `avoid`
        if problems is not None and any(p.avoid for p in problems):
            self.avoid = AvoidTable([p.avoid for p in problems], dtype=dtype)
            self.speed = torch.tensor([p.speed_mps for p in problems], dtype=dtype)[:, None]
        # (B, C) of the last energy call
        self.infeasible = torch.zeros(b, c, dtype=torch.bool)
        self.close = torch.zeros(b, c, dtype=torch.int64)
        self.lengths = torch.zeros(b, c, dtype=dtype)

    def assess(self, xs: torch.Tensor, t_sig: float) -> Assessment:
        """F, the whole dF/dx and the records of the batch's paths `xs`."""
        f, g_len, g_pen = self.energy(xs, t_sig)
        return Assessment(f, g_len + g_pen, self.infeasible, self.close, self.lengths)

    def score(self, length: torch.Tensor, bad: torch.Tensor, near: torch.Tensor) -> torch.Tensor:
        """(B, C) what the best path minimises: the true length (`length`, from the energy call), inf
        where `bad` (a point inside an obstacle), and with `avoid` first the number of samples too close
        to another robot (each counts more than any length)."""
        feasible = torch.where(bad, math.inf, length.double())
        return feasible if self.avoid is None else feasible + CONFLICT_M * near.double()

    def energy(self, xs: torch.Tensor, t_sig: float) -> EnergyParts:
        """F: (B, C) and dF/dx of the interior points, (B, C, n, 2), split into the length term's and
        the penalty's parts."""
        b, c, _ = self.points.shape
        if self.avoid is None and xs.shape[:2] == (b, c):
            return self._energy_compact(xs, t_sig)
        seg = xs[:, :, 1:] - xs[:, :, :-1]
        self.lengths = torch.linalg.norm(seg, dim=-1).sum(-1)
        f_l = (seg**2).sum((-1, -2))
        pts = self.layout.samples(xs)
        z, gz, inside = self._evaluate(pts, t_sig)  # (B, C, M−1, q+1), (..., 2)
        self.infeasible = inside.flatten(2).any(-1)
        z[:, :, 0, 0] = 0.0  # the start is fixed
        f = self.points.delta_l * f_l + (1 - self.delta) * z.sum((-1, -2))
        if self.avoid is not None:  # separation, weighted as F_z: the robots' discs are obstacles in time
            f_s, g_s = self._separation(xs, pts, t_sig)
            f = f + (1 - self.delta) * f_s
            gz = gz + g_s
        # onto each segment's start and end: (B, C, M−1, 2 (x, y), 2 (start, end))
        g_ends = gz.transpose(-1, -2) @ self.layout.spread
        gzp = g_ends[:, :, 1:, :, 0] + g_ends[:, :, :-1, :, 1]  # interior points
        g_l = 2 * (seg[:, :, :-1] - seg[:, :, 1:])  # d Σ L² / d x_i = 2(2x_i − x_{i−1} − x_{i+1})
        if not self.points.uniform and xs.shape[:2] == (b, c):  # a short path's goal and padding are fixed
            g_l, gzp = g_l * self.points.live_f, gzp * self.points.live_f
        return f, self.points.delta_l[..., None, None] * g_l, (1 - self.delta) * gzp

    def _evaluate(self, pts: torch.Tensor, t_sig: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The field's penalty, gradient and hard test at the real samples of `pts`, zero elsewhere."""
        keep = self.layout.keep
        if keep is None or pts.shape[:2] != self.points.shape[:2]:
            z, gz, inside = self.field.evaluate(pts, t_sig, slack_m=self.slack_m)
            assert gz is not None
            return z, gz, inside
        zk, gk, ik = self.field.evaluate(
            pts.reshape(-1, 2).index_select(0, keep), t_sig, slack_m=self.slack_m
        )
        assert gk is not None
        z = pts.new_zeros(pts.shape[:-1]).view(-1).index_copy_(0, keep, zk).view(pts.shape[:-1])
        gz = pts.new_zeros(pts.shape).view(-1, 2).index_copy_(0, keep, gk).view(pts.shape)
        inside = torch.zeros(pts.shape[:-1], dtype=torch.bool).view(-1).index_copy_(0, keep, ik)
        return z, gz, inside.view(pts.shape[:-1])

    def _separation(
        self, xs: torch.Tensor, pts: torch.Tensor, t_sig: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The separation penalty of the samples `pts` (B, C, M−1, q+1, 2) of the paths `xs`: (B, C)
        and its gradient with respect to the samples; a sample's time is the arrival time at its
        segment's start plus its share of the segment's (held constant for the gradient)."""
        assert self.avoid is not None and self.speed is not None
        b = self.points.shape[0]
        tq, sample_mask = self.layout.tq, self.layout.sample_mask
        t = arrival_times_s(xs, self.speed)  # (B, C, M)
        ts = t[:, :, :-1, None] + tq * (t[:, :, 1:] - t[:, :, :-1])[..., None]  # (B, C, M−1, q+1)
        pen, grad, near = self.avoid.penalty(pts.reshape(b, -1, 2), ts.reshape(b, -1), t_sig)
        pen, near, grad = pen.view(ts.shape), near.view(ts.shape), grad.view(pts.shape)
        if not self.points.uniform:  # the padding's samples wait on the goal: no penalty
            pen, near = pen * sample_mask, near & sample_mask
            grad = grad * sample_mask[..., None]
        pen[:, :, 0, 0] = 0.0  # the start is fixed
        self.close = near.flatten(2).sum(-1)
        return pen.sum((-1, -2)), grad

    def _energy_compact(self, xs: torch.Tensor, t_sig: float) -> EnergyParts:
        """`energy` for the batch's (B, C) paths without `avoid`, on the compact samples (the S real
        segments, each with its q + 1 samples), laid out coordinate-major ((q+1, S) per coordinate) so
        that every op runs on contiguous vectors; the penalty's gradient goes onto the segment's two
        ends, and only then into the padded layout."""
        lay, pts = self.layout, self.points
        b, c, m = pts.shape
        seg = xs[:, :, 1:] - xs[:, :, :-1]
        sx, sy = seg[..., 0], seg[..., 1]
        seg_sq = sx * sx + sy * sy  # (B, C, M−1)
        f_l = seg_sq.sum(-1)
        self.lengths = seg_sq.sqrt_().sum(-1)
        z, g_seg, bad_seg = self._compact_penalty(xs, sx, sy, t_sig)
        if pts.uniform:
            z_seg, bad_pad, g_pad = z.sum(0), bad_seg, g_seg
        else:
            bc = b * c
            z_seg = z.new_zeros(bc * (m - 1)).index_copy_(0, lay.seg_real, z.sum(0))
            bad_pad = torch.zeros(bc * (m - 1), dtype=torch.bool).index_copy_(0, lay.seg_real, bad_seg)
            g_pad = g_seg.new_zeros(4, bc * (m - 1)).index_copy_(1, lay.seg_real, g_seg)
        self.infeasible = bad_pad.view(b, c, m - 1).any(-1)
        f = pts.delta_l * f_l + (1 - self.delta) * z_seg.view(b, c, m - 1).sum(-1)
        g_pad = g_pad.view(4, b, c, m - 1)
        gzp = (g_pad[:2, :, :, 1:] + g_pad[2:, :, :, :-1]).permute(1, 2, 3, 0)  # interior points
        g_l = 2 * (seg[:, :, :-1] - seg[:, :, 1:])
        if not pts.uniform:
            g_l, gzp = g_l * pts.live_f, gzp * pts.live_f
        return f, pts.delta_l[..., None, None] * g_l, (1 - self.delta) * gzp

    def _compact_penalty(
        self, xs: torch.Tensor, sx: torch.Tensor, sy: torch.Tensor, t_sig: float
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """On the compact samples of the paths `xs` (segments `sx`, `sy`): the penalty (q+1, S), its
        gradient on each segment's ends, (4, S) rows [start x, start y, end x, end y], and (S,) whether
        a segment has a sample inside an obstacle."""
        lay = self.layout
        q = lay.q
        flat_x, flat_y = xs.reshape(-1, 2).unbind(1)
        ax, ay = flat_x.index_select(0, lay.seg_start), flat_y.index_select(0, lay.seg_start)  # (S,)
        dx, dy = sx.reshape(-1).index_select(0, lay.seg_real), sy.reshape(-1).index_select(0, lay.seg_real)
        px = torch.stack([ax, *(torch.add(ax, dx, alpha=t) for t in lay.t_inner)])  # (q+1, S)
        py = torch.stack([ay, *(torch.add(ay, dy, alpha=t) for t in lay.t_inner)])
        z, gx, gy, inside = self.field.evaluate_xy(px.view(-1), py.view(-1), t_sig, slack_m=self.slack_m)
        z, gx, gy = z.view(q + 1, -1), gx.view(q + 1, -1), gy.view(q + 1, -1)
        z[0].index_fill_(0, lay.first_seg, 0.0)  # the start is fixed
        bad_seg = inside.view(q + 1, -1).any(0)
        # onto each segment's end (Σ t·g over its samples) and start (the rest)
        ex, ey = torch.zeros_like(ax), torch.zeros_like(ay)
        for j, t in enumerate(lay.t_inner):
            ex.add_(gx[j + 1], alpha=t)
            ey.add_(gy[j + 1], alpha=t)
        return z, torch.stack([gx.sum(0).sub_(ex), gy.sum(0).sub_(ey), ex, ey]), bad_seg
