"""The layout of one annealing batch: B problems × C chains × M points, padded to the longest path.

Problem b has its own number of points M_b; the batch is padded to the largest M, the padding points
sitting on the goal (zero-length segments, no penalty samples), so one tensor program serves every
size. `BatchPoints` holds the chains' initial points and the steps' preconditioner: A⁻¹, A the
second-difference matrix of a problem's interior points, is two running sums and a dot product, and
noise of covariance A⁻¹ is a discrete Brownian bridge of Gaussian steps. `SampleLayout` holds where the
penalty is sampled: at the path points and at `subsamples` points along each real segment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

FloatArray = npt.NDArray[np.float64]


def resample(path: FloatArray, m: int) -> FloatArray:
    """(m, 2) points equally spaced by arc length along the polyline `path` (P, 2)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    si = np.linspace(0.0, s[-1], m)
    return np.stack([np.interp(si, s, path[:, 0]), np.interp(si, s, path[:, 1])], axis=1)


def solve_second_difference(
    g: torch.Tensor, lam: torch.Tensor, pos_w: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    """A⁻¹g for g (B, C, n, 2), A the second-difference matrix of each problem's n_b ≤ n interior points
    (g zero beyond n_b): (A⁻¹)_ij = min(i, j) − i·j/(n_b + 1), so A⁻¹g = Σ_{j ≤ i} Σ_{k ≥ j} g_k −
    i/(n_b + 1)·Σ_k k·g_k. lam: (B, 1, n, 1) i/(n_b + 1) (zero beyond n_b), pos_w: (n, 1) i; mask: (B, 1, n,
    1) 1 for i ≤ n_b, None where every n_b = n."""
    tail = g.sum(-2, keepdim=True) - g.cumsum(-2) + g  # Σ_{k ≥ j} g_k
    y = tail.cumsum(-2) - lam * (pos_w * g).sum(-2, keepdim=True)
    return y if mask is None else y * mask


def brownian_bridge(
    w: torch.Tensor, lam: torch.Tensor, end_index: torch.Tensor | None, mask: torch.Tensor | None
) -> torch.Tensor:
    """Gaussian noise of covariance A⁻¹ (`solve_second_difference`) from independent standard steps w
    (B, C, n + 1, 2): the discrete Brownian bridge W_i − i/(n_b + 1)·W_{n_b + 1}, W the running sum of w,
    whose covariance min(i, j) − i·j/(n_b + 1) is A⁻¹. end_index: (B, C, 1, 2) n_b, None where every
    n_b = n."""
    walk = w.cumsum(-2)
    end = walk[:, :, -1:] if end_index is None else torch.gather(walk, 2, end_index)
    y = walk[:, :, :-1] - lam * end
    return y if mask is None else y * mask


@dataclass(frozen=True)
class BatchPoints:
    """The chains' initial points (B, C, M, 2), each problem's M_b, and the preconditioner of the steps
    of the n = M − 2 interior points (the padding beyond a problem's n_b never moves)."""

    x: torch.Tensor  # (B, C, M, 2)
    ms: tuple[int, ...]  # M_b
    m_b: torch.Tensor  # (B,) M_b
    delta_l: torch.Tensor  # (B, 1): δ scaled by 1/ℓ², ℓ = the straight-line distance / (M_b − 1)
    live_f: torch.Tensor  # (B, 1, n, 1): 1 for interior point i ≤ n_b
    lam: torch.Tensor  # (B, 1, n, 1): i/(n_b + 1), zero beyond n_b
    pos_w: torch.Tensor  # (n, 1): i
    end_index: torch.Tensor  # (B, C, 1, 2): where W_{n_b + 1} sits in the bridge's running sum
    uniform: bool  # every M_b = M: no padding, no masks

    @property
    def shape(self) -> tuple[int, int, int]:
        """(B, C, M)."""
        b, c, m, _ = self.x.shape
        return b, c, m

    def precondition(self, g: torch.Tensor) -> torch.Tensor:
        """A⁻¹g of the interior points' gradient g (B, C, n, 2)."""
        return solve_second_difference(g, self.lam, self.pos_w, None if self.uniform else self.live_f)

    def bridge(self, w: torch.Tensor) -> torch.Tensor:
        """Noise of covariance A⁻¹ from the standard steps w (B, C, n + 1, 2)."""
        mask = None if self.uniform else self.live_f
        return brownian_bridge(w, self.lam, None if self.uniform else self.end_index, mask)


def batch_points(
    initial: Sequence[Sequence[FloatArray]],
    ms: Sequence[int],
    chains: int,
    *,
    delta: float,
    resolution_m: float,
    dtype: torch.dtype,
) -> BatchPoints:
    """The batch of B problems: chain j of problem b starts from its initial path j mod (its number of
    initial paths), resampled to M_b points and padded on the goal."""
    m = max(ms)
    n = m - 2  # free interior points of the longest path
    b, c = len(initial), chains
    starts = np.empty((b, c, m, 2))
    for i, paths in enumerate(initial):
        for j in range(c):
            starts[i, j, : ms[i]] = resample(paths[j % len(paths)], ms[i])
            starts[i, j, ms[i] :] = starts[i, j, ms[i] - 1]
    x = torch.as_tensor(starts, dtype=dtype)  # (B, C, M, 2)
    m_b = torch.tensor(ms)
    n_b = m_b - 2  # (B,) interior points per problem
    straight = torch.linalg.norm(x[:, 0, -1] - x[:, 0, 0], dim=-1).clamp(min=resolution_m)  # (B,)
    seg_ref = straight / (m_b - 1).to(dtype)
    pos = torch.arange(1, n + 1)
    live_f = (pos[None] <= n_b[:, None])[:, None, :, None].to(dtype)  # (B, 1, n, 1)
    return BatchPoints(
        x=x,
        ms=tuple(ms),
        m_b=m_b,
        delta_l=(delta / seg_ref**2)[:, None],
        live_f=live_f,
        lam=(pos[None].to(dtype) / (n_b[:, None] + 1).to(dtype))[:, None, :, None] * live_f,
        pos_w=pos.to(dtype)[:, None],
        end_index=n_b.view(b, 1, 1, 1).expand(b, c, 1, 2),
        uniform=min(ms) == m,
    )


@dataclass(frozen=True)
class SampleLayout:
    """Where the penalty is sampled: each segment's start and its q interior points, at t = 1/(q+1), ...
    along it; a sample at a + t·(b − a) passes (1 − t) of its gradient to a and t to b. The padding's
    zero-length segments at the goal have no samples."""

    q: int
    tq: torch.Tensor  # (q+1,): 0 (the point itself), 1/(q+1), ...
    spread: torch.Tensor  # (q+1, 2): the weights of each sample's gradient on the segment's two ends
    sample_mask: torch.Tensor  # (B, C, M−1, q+1): the real segments' samples
    keep: torch.Tensor | None  # their flat indices over (B, C, M−1, q+1); None where all are real
    # the compact layout, for the batch's own (B, C) paths: the S real segments flat over (B, C, M−1)
    seg_real: torch.Tensor  # (S,)
    seg_start: torch.Tensor  # (S,): the flat (B·C·M) index of each segment's first point
    first_seg: torch.Tensor  # each chain's first segment, in S
    t_inner: tuple[float, ...]  # the interior samples' positions along the segment

    def samples(self, xs: torch.Tensor) -> torch.Tensor:
        """(B, C, M−1, q+1, 2): each segment's start and its q interior sample points."""
        a, d = xs[:, :, :-1, None], (xs[:, :, 1:] - xs[:, :, :-1])[:, :, :, None]
        return a + self.tq[:, None] * d


def sample_layout(points: BatchPoints, subsamples: int) -> SampleLayout:
    """The penalty samples of the batch `points`, `subsamples` inside each segment."""
    b, c, m = points.shape
    q = subsamples
    tq = torch.arange(q + 1, dtype=points.x.dtype)[: q + 1] / (q + 1)
    real = torch.arange(m - 1)[None] <= (points.m_b - 2)[:, None]  # (B, M−1)
    sample_mask = real[:, None, :, None].expand(b, c, m - 1, q + 1)
    seg_real = real[:, None, :].expand(b, c, m - 1).flatten().nonzero().squeeze(1)
    return SampleLayout(
        q=q,
        tq=tq,
        spread=torch.stack([1 - tq, tq], -1),
        sample_mask=sample_mask,
        keep=None if points.uniform else sample_mask.flatten().nonzero().squeeze(1),
        seg_real=seg_real,
        seg_start=seg_real + seg_real // (m - 1),
        first_seg=(seg_real % (m - 1) == 0).nonzero().squeeze(1),
        t_inner=tuple(float(t) for t in tq[1:]),
    )
