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

Temperature cutoff (`cutoff_z`): the pairs come from a finer bucket grid of their own, each bucket's
obstacles sorted by the distance between the bucket and the obstacle's bounding box, with one count per
reach level. At hidden temperature T a pair is evaluated only where the obstacle may lie within
r(T) = T·x/κ of the point: beyond, every edge but one is satisfied at best and the one violated by the most
has u ≥ κ·d (κ = cos(θ/2) for the widest exterior angle θ of any obstacle's corners, 1/√2 for rectangles),
so h ≤ σ(−x) and Z ≤ σ((σ(−x) − 0.5)/T_o) = `cutoff_z`. The skipped pairs change Σ Z by at most
`cutoff_z` each; the AND neuron's floor σ(−0.5/T_o) is below it, and the gradient of a skipped pair is below
cutoff_z·E/(4·T_o·T). As T cools from soft to sharp, a point costs only the few obstacles that can still
matter, instead of every obstacle within the softest temperature's reach.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from edge_server.planning.penalty_tables import box_offsets, bucket_pairs, corner_cos, halfplane_table
from shared.geometry import ConvexPolygon

# Temperature of the AND neuron (dimensionless); the hidden temperature is the annealed one. A point that
# violates exactly one edge inequality (beside an obstacle, in line with it) still gets Z = f(−0.5) =
# σ(−0.5/T_o), 4.5e-5 here; lower would sharpen the boundary beyond what the hidden temperature sets.
OUTPUT_TEMPERATURE = 0.05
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
        cutoff_z: float | None = None,
        pair_bucket_m: float | None = None,
    ) -> None:
        """`cutoff_z` (None = evaluate every pair within `reach_m`): skip the pairs whose output is provably
        at most this (module docstring); `pair_bucket_m`: the bucket of the pairs' grid (default
        `bucket_m`)."""
        if cutoff_z is not None and not 0.0 < cutoff_z < 0.5:
            raise ValueError(f"cutoff_z must lie in (0, 0.5), got {cutoff_z}")
        self.dtype = dtype
        self.bucket_m = float(bucket_m)
        self.reach_m = float(reach_m)
        k = len(polygons)
        hp, boxes = halfplane_table(polygons)
        self.count = k
        self.edges = e_max = hp.shape[1]
        self.halfplanes = torch.as_tensor(hp, dtype=dtype)
        coarse = self._init_buckets(boxes[:k], bounds, reach_m, bucket_m)
        # Rows laid out coefficient-, edge- and obstacle-major with the point last, (3, E, Kp, N) once
        # gathered: every op of the hot path then runs on contiguous length-N vectors, and the sums over
        # edges and obstacles add whole slices instead of reducing short inner rows.
        self._rows = self.halfplanes.permute(2, 1, 0).reshape(3 * e_max, k + 1).contiguous()  # (3E, K+1)
        self.cutoff_z = cutoff_z
        csr_ids = self._init_pairs(boxes[:k], bounds, reach_m, float(pair_bucket_m or bucket_m))
        # x of the cutoff: h ≤ σ(−x) makes Z ≤ cutoff_z; κ of the obstacles' sharpest corner
        self._cutoff_x = 0.0 if cutoff_z is None else _cutoff_x(cutoff_z, polygons)
        self.sparse = bool(coarse.mean() <= SPARSE_FILL * self.per_point)
        # axis-aligned rectangles (the grid's merged cells at radius 0): each edge's u is one coordinate
        # minus a bound, so a pair needs 4 numbers instead of 3E, and the gradient is two differences
        self._csr_boxes: torch.Tensor | None = None
        boxes_c = box_offsets(hp[:k]) if k else None
        if boxes_c is not None:
            self._csr_boxes = torch.as_tensor(boxes_c, dtype=dtype).t()[:, csr_ids].contiguous()  # (4, nnz)
        size = self.nx * self.ny * 3 * self.per_point * e_max * self._rows.element_size()
        self._bucket_rows: torch.Tensor | None = None
        if size <= _BUCKET_TABLE_MAX_BYTES:
            # (3E·Kp, buckets): the rows of every bucket's obstacles, gathered once
            gathered = self._rows[:, self.table.t()]  # (3E, Kp, buckets)
            self._bucket_rows = gathered.reshape(3 * e_max * self.per_point, -1).contiguous()
        self._use_bucket_rows = self._use_box_pairs = True

    @property
    def bucket_table(self) -> bool:
        """Whether the dense path reads each bucket's rows from the table gathered at construction (a
        field whose table would be too large has none). Set False to gather them per point through the
        obstacle ids instead: the same values, up to summation order."""
        return self._use_bucket_rows and self._bucket_rows is not None

    @bucket_table.setter
    def bucket_table(self, on: bool) -> None:
        self._use_bucket_rows = on

    @property
    def box_pairs(self) -> bool:
        """Whether the pairs' path evaluates each pair from its rectangle's four bounds (only where every
        obstacle is an axis-aligned rectangle). Set False for the general half-plane rows: the same values,
        gradient and hard test, up to rounding."""
        return self._use_box_pairs and self._csr_boxes is not None

    @box_pairs.setter
    def box_pairs(self, on: bool) -> None:
        self._use_box_pairs = on

    def _init_buckets(
        self, boxes: np.ndarray, bounds: tuple[float, float, float, float], reach_m: float, bucket_m: float
    ) -> np.ndarray:
        """The padded bucket table: per bucket of the `bucket_m` grid the ids of the obstacles (bounding
        `boxes` (K, 4)) within `reach_m`, padded with the dummy to the most any bucket holds (Kp). Returns
        each bucket's count."""
        k = len(boxes)
        x0, y0, x1, y1 = bounds
        self.x0 = x0 - reach_m
        self.y0 = y0 - reach_m
        self.nx = max(1, math.ceil((x1 - x0 + 2 * reach_m) / bucket_m))
        self.ny = max(1, math.ceil((y1 - y0 + 2 * reach_m) / bucket_m))
        c_bucket, c_id, _ = bucket_pairs(boxes, reach_m, bucket_m, self.x0, self.y0, self.nx, self.ny)
        coarse = np.bincount(c_bucket, minlength=self.nx * self.ny)
        self.per_point = max(1, int(coarse.max(initial=0)))
        table = np.full((self.nx * self.ny, self.per_point), k, dtype=np.int64)
        rank = np.arange(len(c_bucket)) - (np.cumsum(coarse) - coarse)[c_bucket]
        table[c_bucket, rank] = c_id
        self.table = torch.as_tensor(table)
        return coarse

    def _init_pairs(
        self,
        boxes: np.ndarray,
        bounds: tuple[float, float, float, float],
        reach_m: float,
        pair_bucket_m: float,
    ) -> torch.Tensor:
        """The bucket lists without the padding (CSR), on the pairs' own grid of `pair_bucket_m`: a point
        costs only the obstacles its bucket really has, which on most maps is about half of Kp; `evaluate`
        works on (point, obstacle) pairs. Each bucket's obstacles are sorted by distance, with a count per
        reach level. Returns the obstacle id of each CSR entry."""
        x0, y0, x1, y1 = bounds
        self._pb = pair_bucket_m
        self._px0, self._py0 = x0 - reach_m, y0 - reach_m
        self._pnx = max(1, math.ceil((x1 - x0 + 2 * reach_m) / self._pb))
        self._pny = max(1, math.ceil((y1 - y0 + 2 * reach_m) / self._pb))
        p_bucket, p_id, p_dist = bucket_pairs(
            boxes, reach_m, self._pb, self._px0, self._py0, self._pnx, self._pny
        )
        n_buckets = self._pnx * self._pny
        # reach levels: reach_m, then down by √2 to a quarter of the pairs' bucket (every level keeps the
        # obstacles whose box touches the bucket, so the hard test sees the same obstacles at each)
        levels = [float(reach_m)]
        while self.cutoff_z is not None and levels[-1] > self._pb / 4:
            levels.append(levels[-1] / math.sqrt(2))
        self._levels = levels
        self._level_counts = [
            torch.as_tensor(np.bincount(p_bucket[p_dist <= r], minlength=n_buckets).astype(np.int32))
            for r in levels
        ]
        self._count = self._level_counts[0]
        counts = np.bincount(p_bucket, minlength=n_buckets)
        self._start = torch.as_tensor(np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64))
        csr_ids = torch.as_tensor(p_id)
        self._csr_rows = self._rows.index_select(1, csr_ids).contiguous()  # (3E, Σ counts)
        return csr_ids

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
        if self._bucket_rows is not None and self._use_bucket_rows:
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

    def evaluate_xy(
        self, x: torch.Tensor, y: torch.Tensor, temperature_m: float, *, slack_m: float = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """`evaluate` for points given as two coordinate vectors x, y (N,) (contiguous: every op of the
        hot path then runs on contiguous vectors): Σ Z (N,), dZ/dx (N,), dZ/dy (N,), the hard test (N,)."""
        if not self.sparse:
            z, g, inside = self.evaluate(torch.stack([x, y], -1), temperature_m, slack_m=slack_m)
            assert g is not None
            return z, g[:, 0], g[:, 1], inside
        z, gx, gy, inside = self._pairs(x, y, temperature_m, with_grad=True, slack_m=slack_m)
        assert gx is not None and gy is not None
        return z, gx, gy, inside

    def _evaluate_pairs(
        self, points: torch.Tensor, temperature_m: float, *, with_grad: bool, slack_m: float
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """`evaluate` over the (point, nearby obstacle) pairs, without the padding to Kp: the same values
        (up to the order of the sums over obstacles)."""
        shape = points.shape[:-1]
        flat = points.reshape(-1, 2)
        z, gx, gy, inside = self._pairs(
            flat[:, 0], flat[:, 1], temperature_m, with_grad=with_grad, slack_m=slack_m
        )
        if gx is None or gy is None:
            return z.view(shape), None, inside.view(shape)
        return z.view(shape), torch.stack([gx, gy], -1).view(*shape, 2), inside.view(shape)

    def _pairs(
        self, px: torch.Tensor, py: torch.Tensor, temperature_m: float, *, with_grad: bool, slack_m: float
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, torch.Tensor]:
        """The pairs' network for the points (px, py) (N,): Σ Z, dZ/dx, dZ/dy (None without the gradient)
        and the hard test. Only the points with at least one pair take part in the pair arithmetic: at a
        sharp temperature most points have none."""
        n = px.shape[0]
        bucket = self.pair_bucket(px, py)
        count = self.pair_counts(temperature_m).index_select(0, bucket)  # (N,)
        active = count.nonzero().squeeze(1)  # (A,) the points with pairs
        count = count.index_select(0, active)
        local = torch.repeat_interleave(count.long())  # (P,) each pair's point among the active ones
        owner = active.index_select(0, local)  # (P,) ... among all N
        pairs = owner.shape[0]
        # a pair's position in the CSR lists: its bucket's start plus its rank among its point's pairs
        shift = self._start.index_select(0, bucket.index_select(0, active)) - (count.cumsum(0) - count)
        pos = torch.arange(pairs).add_(shift.index_select(0, local))
        x, y = px.index_select(0, owner), py.index_select(0, owner)  # (P,) each
        boxes = self._csr_boxes if self._use_box_pairs else None
        if boxes is not None:
            c4 = boxes.index_select(1, pos)  # (4, P)
            u = torch.empty_like(c4)
            torch.sub(c4[0], x, out=u[0])
            torch.add(c4[1], x, out=u[1])
            torch.sub(c4[2], y, out=u[2])
            torch.add(c4[3], y, out=u[3])
        else:
            rows = self._csr_rows.index_select(1, pos).view(3, self.edges, pairs)
            u = torch.addcmul(rows[2], rows[0], x).addcmul_(rows[1], y)  # (E, P), < 0 inside edge e
        inside, h, z, total = self._network(u, owner, n, temperature_m, slack_m)
        if not with_grad:
            return total, None, None, inside
        w = (h - h * h).mul_(z - z * z)  # (E, P)
        k = -1.0 / (OUTPUT_TEMPERATURE * temperature_m)
        if boxes is not None:
            # rows [−1, 0, c0], [1, 0, c1], [0, −1, c2], [0, 1, c3]: the normals are ±x, ±y
            gx, gy = (w[1] - w[0]).mul_(k), (w[3] - w[2]).mul_(k)
        else:
            gx, gy = (rows[0] * w).sum(0).mul_(k), (rows[1] * w).sum(0).mul_(k)
        return (
            total,
            px.new_zeros(n).index_add_(0, owner, gx),
            px.new_zeros(n).index_add_(0, owner, gy),
            inside,
        )

    def pair_bucket(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """(N,) int64 bucket of the pairs' grid (`pair_bucket_m`) of each point (x, y), two coordinate
        vectors (N,), clamped to the grid: the index into `pair_counts`."""
        # the bucket in floating point (exact: far fewer buckets than 2^24), then one conversion
        c = x.sub(self._px0).mul_(1.0 / self._pb).floor_().clamp_(0, self._pnx - 1)
        r = y.sub(self._py0).mul_(1.0 / self._pb).floor_().clamp_(0, self._pny - 1)
        return r.mul_(self._pnx).add_(c).long()

    def pair_counts(self, temperature_m: float) -> torch.Tensor:
        """(buckets,) int32: per bucket of the pairs' grid (`pair_bucket`), how many of its (distance-sorted)
        obstacles the temperature needs, the pairs a point there costs: those within the smallest reach
        level that covers r(T) (all within `reach_m` without a cutoff)."""
        if self.cutoff_z is None:
            return self._count
        need = self._cutoff_x * temperature_m
        level = 0
        while level + 1 < len(self._levels) and self._levels[level + 1] >= need:
            level += 1
        return self._level_counts[level]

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

    def inside_any(self, points: torch.Tensor, *, slack_m: float = 0.0) -> torch.Tensor:
        """(...,) bool: the point lies more than `slack_m` deep inside a nearby obstacle (the hard test
        behind the soft one)."""
        flat = points.reshape(-1, 2)
        rows = self._rows_near(flat)
        u = torch.addcmul(rows[2], rows[0], flat[:, 0]).addcmul_(rows[1], flat[:, 1])
        return (u.amax(0).amin(0) < -slack_m).view(points.shape[:-1])


def _cutoff_x(cutoff_z: float, polygons: Sequence[ConvexPolygon]) -> float:
    """x/κ of the temperature cutoff (module docstring): h ≤ σ(−x) makes Z ≤ `cutoff_z`, and κ is the
    polygons' sharpest corner's, so a pair further than T·x/κ from its point is skipped."""
    h_max = 0.5 + OUTPUT_TEMPERATURE * math.log(cutoff_z / (1 - cutoff_z))
    if h_max <= 0:
        raise ValueError(f"cutoff_z {cutoff_z} is below the AND neuron's floor")
    return math.log(1 / h_max - 1) / corner_cos(polygons)
