"""The method's neural-network collision penalty, batched on torch, with spatial culling.

Penalty network of one convex obstacle k (method, three layers): input (x, y); one hidden sigmoid neuron
per edge inequality a_e·x + b_e·y + c_e < 0 (inside), h_e = f(−(a_e·x + b_e·y + c_e)); an output neuron
that ANDs them with threshold −(E_k − 0.5): Z^k = f_o(Σ_e h_e − (E_k − 0.5)); f(u) = 1 / (1 + e^(−u/T)).
Z^k ≈ 1 inside the obstacle and ≈ 0 outside; the hidden temperature T (metres) sets how far the soft
boundary reaches and is annealed from soft to sharp; the output neuron has its own fixed temperature.

Culling: the obstacles are binned into square buckets; a point sees only the obstacles whose bounding
box lies within `reach_m` of its bucket, padded to the most any bucket holds (Kp). The cost per point is
O(Kp·E), independent of how many obstacles the map holds elsewhere. The half-plane rows of each bucket's
obstacles are gathered once, at construction, into a per-bucket table laid out (3, Kp, E), so a point costs
one contiguous row gather (where that table would be large, the rows are gathered per point through the
obstacle ids instead, to the same values); the hot path is a handful of fused element-wise ops. Where
the buckets hold on average well under Kp obstacles (`SPARSE_FILL`), the penalty runs over the (point,
nearby obstacle) pairs instead, without the padding, and sums them per point (`index_add_`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from shared.geometry import ConvexPolygon

# Temperature of the AND neuron (dimensionless); the hidden temperature is the annealed one. A point that
# violates exactly one edge inequality (beside an obstacle, in line with it) still gets Z = f(−0.5) =
# σ(−0.5/T_o), 4.5e-5 here; lower would sharpen the boundary beyond what the hidden temperature sets.
OUTPUT_TEMPERATURE = 0.05
_BIG = 1e4  # metres: a half-plane row this far off is exactly satisfied (or violated) by every point
_BUCKET_TABLE_MAX_BYTES = 64 << 20  # beyond this, gather the rows per point through the obstacle ids
# evaluate (point, obstacle) pairs rather than points × Kp where the buckets hold on average at most this
# share of Kp (the pairs cost a few index operations more per point)
SPARSE_FILL = 0.75


class ObstacleField:
    """Convex obstacles as padded half-plane tensors plus a bucket table for culling.

    halfplanes: (K, E, 3) rows [a, b, c], unit normals, a·x + b·y + c < 0 inside; padded rows masked.
    """

    def __init__(
        self,
        polygons: Sequence[ConvexPolygon],
        bounds: tuple[float, float, float, float],
        *,
        bucket_m: float,
        reach_m: float,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.dtype = dtype
        self.bucket_m = float(bucket_m)
        self.reach_m = float(reach_m)
        k = len(polygons)
        e_max = max((len(p.vertices) for p in polygons), default=3)
        # Row k is a dummy obstacle that no point is inside (every row 0·x + 0·y + BIG < 0 fails, so Z = 0
        # exactly); the buckets pad with it. A polygon's unused rows are 0·x + 0·y − BIG < 0, always true
        # (h = 1 exactly). Both have h(1 − h) = 0: no gradient, and no masks in the hot loop.
        hp = np.zeros((k + 1, e_max, 3))
        hp[:, :, 2] = -_BIG
        hp[k, :, 2] = _BIG
        boxes = np.zeros((max(k, 1), 4))
        for i, poly in enumerate(polygons):
            rows = poly.halfplanes()
            hp[i, : len(rows)] = rows
            boxes[i] = poly.bounds()
        self.count = k
        self.edges = e_max
        self.halfplanes = torch.as_tensor(hp, dtype=dtype)
        # bucket table
        x0, y0, x1, y1 = bounds
        self.x0 = x0 - reach_m
        self.y0 = y0 - reach_m
        self.nx = max(1, math.ceil((x1 - x0 + 2 * reach_m) / bucket_m))
        self.ny = max(1, math.ceil((y1 - y0 + 2 * reach_m) / bucket_m))
        lists: list[list[int]] = [[] for _ in range(self.nx * self.ny)]
        for i in range(k):
            bx0, by0, bx1, by1 = boxes[i]
            c0 = int(np.clip(math.floor((bx0 - reach_m - self.x0) / bucket_m), 0, self.nx - 1))
            c1 = int(np.clip(math.floor((bx1 + reach_m - self.x0) / bucket_m), 0, self.nx - 1))
            r0 = int(np.clip(math.floor((by0 - reach_m - self.y0) / bucket_m), 0, self.ny - 1))
            r1 = int(np.clip(math.floor((by1 + reach_m - self.y0) / bucket_m), 0, self.ny - 1))
            for r in range(r0, r1 + 1):
                base = r * self.nx
                for c in range(c0, c1 + 1):
                    lists[base + c].append(i)
        self.per_point = max(1, max((len(v) for v in lists), default=1))
        table = np.full((len(lists), self.per_point), k, dtype=np.int64)
        for b, ids in enumerate(lists):
            table[b, : len(ids)] = ids
        self.table = torch.as_tensor(table)
        # Rows laid out coefficient-, edge- and obstacle-major with the point last, (3, E, Kp, N) once
        # gathered: every op of the hot path then runs on contiguous length-N vectors, and the sums over
        # edges and obstacles add whole slices instead of reducing short inner rows.
        self._rows = self.halfplanes.permute(2, 1, 0).reshape(3 * e_max, k + 1).contiguous()  # (3E, K+1)
        # the same lists without the padding (CSR): a point costs only the obstacles its bucket really has,
        # which on most maps is about half of Kp; `evaluate` works on (point, obstacle) pairs
        counts = np.array([len(v) for v in lists], dtype=np.int64)
        self._count = torch.as_tensor(counts)
        self._start = torch.as_tensor(np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64))
        csr_ids = torch.as_tensor(np.array([i for v in lists for i in v], dtype=np.int64))
        self._csr_rows = self._rows.index_select(1, csr_ids).contiguous()  # (3E, Σ counts)
        self.sparse = bool(counts.mean() <= SPARSE_FILL * self.per_point)
        # axis-aligned rectangles (the grid's merged cells at radius 0): each edge's u is one coordinate
        # minus a bound, so a pair needs 4 numbers instead of 3E, and the gradient is two differences
        self._csr_boxes: torch.Tensor | None = None
        boxes_c = _box_offsets(hp[:k]) if k else None
        if boxes_c is not None:
            self._csr_boxes = torch.as_tensor(boxes_c, dtype=dtype).t()[:, csr_ids].contiguous()  # (4, nnz)
        size = len(lists) * 3 * self.per_point * e_max * self._rows.element_size()
        self._bucket_rows: torch.Tensor | None = None
        if size <= _BUCKET_TABLE_MAX_BYTES:
            # (3E·Kp, buckets): the rows of every bucket's obstacles, gathered once
            gathered = self._rows[:, self.table.t()]  # (3E, Kp, buckets)
            self._bucket_rows = gathered.reshape(3 * e_max * self.per_point, -1).contiguous()

    def bucket(self, points: torch.Tensor) -> torch.Tensor:
        """(...,) int64 bucket of each point of `points` (..., 2), clamped to the table."""
        c = ((points[..., 0] - self.x0) / self.bucket_m).floor().long().clamp_(0, self.nx - 1)
        r = ((points[..., 1] - self.y0) / self.bucket_m).floor().long().clamp_(0, self.ny - 1)
        return r.mul_(self.nx).add_(c)

    def nearby(self, points: torch.Tensor) -> torch.Tensor:
        """(..., Kp) ids of the obstacles near each point of `points` (..., 2); `count` (the dummy) pads."""
        return self.table[self.bucket(points)]

    def _rows_near(self, flat: torch.Tensor) -> torch.Tensor:
        """(3, E, Kp, N) half-plane coefficients a, b, c of the obstacles near each point of `flat` (N, 2)."""
        n = flat.shape[0]
        bucket = self.bucket(flat)
        if self._bucket_rows is not None:
            return self._bucket_rows.index_select(1, bucket).view(3, self.edges, self.per_point, n)
        ids = self.table.index_select(0, bucket)  # (N, Kp)
        rows = self._rows.index_select(1, ids.flatten()).view(3, self.edges, n, self.per_point)
        return rows.transpose(2, 3)

    def penalty(
        self, points: torch.Tensor, temperature_m: float, *, with_grad: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Σ_k Z^k at each point and its gradient.

        points: (..., 2) metres. Returns Z: (...,) the summed penalty of the nearby obstacles, and
        dZ/dp: (..., 2) (None unless with_grad). The gradient is analytic:
        dZ/dp = Z(1 − Z)/T_o · Σ_e h_e(1 − h_e)·(−n_e)/T.
        """
        z, g, _ = self.evaluate(points, temperature_m, with_grad=with_grad)
        return z, g

    def evaluate(
        self, points: torch.Tensor, temperature_m: float, *, with_grad: bool = True, slack_m: float = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """`penalty`, plus the hard test of `inside_any` from the same half-plane values (one gather)."""
        if self.sparse:
            return self._evaluate_pairs(points, temperature_m, with_grad=with_grad, slack_m=slack_m)
        shape = points.shape[:-1]
        flat = points.reshape(-1, 2)
        rows = self._rows_near(flat)  # (3, E, Kp, N)
        x, y = flat[:, 0], flat[:, 1]
        u = torch.addcmul(rows[2], rows[0], x).addcmul_(rows[1], y)  # (E, Kp, N), < 0 inside edge e
        # inside obstacle k: the largest of its edges' u is below −slack
        inside = u.amax(0).amin(0) < -slack_m
        h = torch.sigmoid(u.mul_(-1.0 / temperature_m))  # hidden layer
        # output (AND) neuron, threshold −(E_k − 0.5); unused rows add exactly 1 each, so use E_max
        z = torch.sigmoid(h.sum(0).sub_(self.edges - 0.5).mul_(1.0 / OUTPUT_TEMPERATURE))  # (Kp, N)
        total = z.sum(0)
        if not with_grad:
            return total.view(shape), None, inside.view(shape)
        # dZ/dp = Σ_k Z_k(1 − Z_k)/T_o · Σ_e h_e(1 − h_e)·(−n_e)/T
        w = (h - h * h).mul_(z - z * z)  # (E, Kp, N)
        grad = (rows[:2] * w).sum((1, 2)).mul_(-1.0 / (OUTPUT_TEMPERATURE * temperature_m))  # (2, N)
        return total.view(shape), grad.t().reshape(*shape, 2), inside.view(shape)

    def _evaluate_pairs(
        self, points: torch.Tensor, temperature_m: float, *, with_grad: bool, slack_m: float
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """`evaluate` over the (point, nearby obstacle) pairs, without the padding to Kp: the same values
        (up to the order of the sums over obstacles)."""
        shape = points.shape[:-1]
        flat = points.reshape(-1, 2)
        n = flat.shape[0]
        bucket = self.bucket(flat)
        count = self._count.index_select(0, bucket)  # (N,)
        owner = torch.repeat_interleave(count)  # (P,) the point of each pair
        pairs = owner.shape[0]
        # a pair's position in the CSR lists: its bucket's start plus its rank among its point's pairs
        shift = self._start.index_select(0, bucket) - (count.cumsum(0) - count)
        pos = torch.arange(pairs).add_(shift.index_select(0, owner))
        if self._csr_boxes is not None:
            return self._evaluate_boxes(flat, shape, owner, pos, temperature_m, with_grad, slack_m)
        rows = self._csr_rows.index_select(1, pos).view(3, self.edges, pairs)
        xy = flat.t().contiguous().index_select(1, owner)  # (2, P)
        u = torch.addcmul(rows[2], rows[0], xy[0]).addcmul_(rows[1], xy[1])  # (E, P), < 0 inside edge e
        inside, h, z, total = self._network(u, owner, n, temperature_m, slack_m)
        if not with_grad:
            return total.view(shape), None, inside.view(shape)
        w = (h - h * h).mul_(z - z * z)  # (E, P)
        g = (rows[:2] * w).sum(1).mul_(-1.0 / (OUTPUT_TEMPERATURE * temperature_m))  # (2, P)
        grad = flat.new_zeros(2, n).index_add_(1, owner, g)
        return total.view(shape), grad.t().reshape(*shape, 2), inside.view(shape)

    def _network(
        self, u: torch.Tensor, owner: torch.Tensor, n: int, temperature_m: float, slack_m: float
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The three layers on the edge values u (E, P) of the pairs (`owner`: each pair's point of n):
        whether each point lies more than `slack_m` deep in some obstacle (n,), the hidden neurons h
        (E, P), the pairs' outputs z (P,) and each point's total Σ_k Z (n,). Overwrites u."""
        deep = (u.amax(0) < -slack_m).to(u.dtype)
        inside = u.new_zeros(n).index_add_(0, owner, deep) > 0
        h = torch.sigmoid(u.mul_(-1.0 / temperature_m))
        z = torch.sigmoid(h.sum(0).sub_(self.edges - 0.5).mul_(1.0 / OUTPUT_TEMPERATURE))  # (P,)
        total = u.new_zeros(n).index_add_(0, owner, z)
        return inside, h, z, total

    def _evaluate_boxes(
        self,
        flat: torch.Tensor,
        shape: torch.Size,
        owner: torch.Tensor,
        pos: torch.Tensor,
        temperature_m: float,
        with_grad: bool,
        slack_m: float,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """`_evaluate_pairs` where every obstacle is an axis-aligned rectangle: rows [−1, 0, c0], [1, 0, c1],
        [0, −1, c2], [0, 1, c3], so u = (c0 − x, c1 + x, c2 − y, c3 + y) and the normals are ±x, ±y."""
        assert self._csr_boxes is not None
        n = flat.shape[0]
        c = self._csr_boxes.index_select(1, pos)  # (4, P)
        x = flat[:, 0].index_select(0, owner)
        y = flat[:, 1].index_select(0, owner)
        u = torch.empty_like(c)
        torch.sub(c[0], x, out=u[0])
        torch.add(c[1], x, out=u[1])
        torch.sub(c[2], y, out=u[2])
        torch.add(c[3], y, out=u[3])
        inside, h, z, total = self._network(u, owner, n, temperature_m, slack_m)
        if not with_grad:
            return total.view(shape), None, inside.view(shape)
        w = (h - h * h).mul_(z - z * z)  # (4, P)
        k = -1.0 / (OUTPUT_TEMPERATURE * temperature_m)
        g = torch.stack([w[1] - w[0], w[3] - w[2]]).mul_(k)  # (2, P)
        grad = flat.new_zeros(2, n).index_add_(1, owner, g)
        return total.view(shape), grad.t().reshape(*shape, 2), inside.view(shape)

    def inside_any(self, points: torch.Tensor, *, slack_m: float = 0.0) -> torch.Tensor:
        """(...,) bool: the point lies more than `slack_m` deep inside a nearby obstacle (the hard test
        behind the soft one)."""
        flat = points.reshape(-1, 2)
        rows = self._rows_near(flat)
        u = torch.addcmul(rows[2], rows[0], flat[:, 0]).addcmul_(rows[1], flat[:, 1])
        return (u.amax(0).amin(0) < -slack_m).view(points.shape[:-1])


def _box_offsets(hp: np.ndarray) -> np.ndarray | None:
    """(K, 4) offsets [c0, c1, c2, c3] of the rows [−1, 0, c0], [1, 0, c1], [0, −1, c2], [0, 1, c3] where
    every obstacle of the half-plane table `hp` (K, E, 3) is an axis-aligned rectangle (four edges, unit
    normals −x, +x, −y, +y in any order, up to rounding); None otherwise."""
    if hp.shape[1] != 4:
        return None
    normals = ((-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0))
    out = np.empty((hp.shape[0], 4))
    for i, rows in enumerate(hp):
        for j, (a, b) in enumerate(normals):
            hit = np.nonzero((np.abs(rows[:, 0] - a) < 1e-9) & (np.abs(rows[:, 1] - b) < 1e-9))[0]
            if len(hit) != 1:
                return None
            out[i, j] = rows[hit[0], 2]
    return out
