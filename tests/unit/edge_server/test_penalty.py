"""The penalty network: output and gradient against hand-computed values and finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from edge_server.planning.penalty import OUTPUT_TEMPERATURE, ObstacleField
from shared.geometry import Circle, ConvexPolygon

SQUARE = ConvexPolygon.rectangle(0.0, 0.0, 1.0, 1.0)


def field(polys: list[ConvexPolygon], *, reach: float = 2.0) -> ObstacleField:
    return ObstacleField(polys, (-5.0, -5.0, 5.0, 5.0), bucket_m=1.0, reach_m=reach, dtype=torch.float64)


def random_rectangles(rng: np.random.Generator, n: int) -> list[ConvexPolygon]:
    """`n` axis-aligned rectangles of 0.1-1 m sides in the square [-4.5, 5]²."""
    out = []
    for _ in range(n):
        x, y = rng.uniform(-4.5, 4.0, size=2)
        out.append(ConvexPolygon.rectangle(x, y, x + rng.uniform(0.1, 1.0), y + rng.uniform(0.1, 1.0)))
    return out


def sig(u: float) -> float:
    return 1.0 / (1.0 + math.exp(-u))


def hand_z(x: float, y: float, t: float) -> float:
    """The method's network for the unit square, written out neuron by neuron."""
    # edge inequalities of [0,1]²: −x < 0, x − 1 < 0, −y < 0, y − 1 < 0
    u = [-x, x - 1.0, -y, y - 1.0]
    hidden = [sig(-ui / t) for ui in u]
    return sig((sum(hidden) - (4 - 0.5)) / OUTPUT_TEMPERATURE)


def test_centre_of_the_square_by_hand() -> None:
    # centre: every edge is 0.5 away, h = σ(0.5/0.1) = 0.993307, Σh = 3.973229, Z = σ(4.73229/1) ...
    h = 1 / (1 + math.exp(-5.0))
    z_expected = 1 / (1 + math.exp(-(4 * h - 3.5) / OUTPUT_TEMPERATURE))
    z, _ = field([SQUARE]).penalty(torch.tensor([[0.5, 0.5]], dtype=torch.float64), 0.1)
    assert float(z[0]) == pytest.approx(z_expected, rel=1e-12)
    assert z_expected > 0.99


@pytest.mark.parametrize(
    "xy", [(0.5, 0.5), (0.05, 0.5), (-0.05, 0.5), (1.02, 1.03), (-0.3, 0.2), (0.9, -0.01)]
)
@pytest.mark.parametrize("t", [0.5, 0.1, 0.02])
def test_output_matches_the_neuron_by_neuron_network(xy: tuple[float, float], t: float) -> None:
    z, _ = field([SQUARE]).penalty(torch.tensor([xy], dtype=torch.float64), t)
    assert float(z[0]) == pytest.approx(hand_z(*xy, t), rel=1e-10, abs=1e-14)


def test_inside_is_one_outside_is_zero_at_low_temperature() -> None:
    f = field([SQUARE])
    pts = torch.tensor([[0.5, 0.5], [0.2, 0.8], [1.5, 0.5], [-0.5, -0.5], [3.0, 3.0]], dtype=torch.float64)
    z, _ = f.penalty(pts, 0.01)
    assert z[:2].min() > 0.99
    assert z[2:].max() < 0.01
    assert f.inside_any(pts).tolist() == [True, True, False, False, False]


def test_gradient_matches_finite_differences() -> None:
    f = field([SQUARE, ConvexPolygon([[2, 2], [3, 2], [2.5, 3]]), Circle(-2.0, 1.0, 0.7).as_polygon(12)])
    rng = np.random.default_rng(0)
    pts = torch.tensor(rng.uniform(-3.5, 3.5, size=(300, 2)), dtype=torch.float64)
    for t in (0.3, 0.05):
        _, g = f.penalty(pts, t)
        assert g is not None
        eps = 1e-6
        for d in range(2):
            dp = torch.zeros_like(pts)
            dp[:, d] = eps
            zp, _ = f.penalty(pts + dp, t, with_grad=False)
            zm, _ = f.penalty(pts - dp, t, with_grad=False)
            fd = (zp - zm) / (2 * eps)
            assert torch.allclose(g[:, d], fd, rtol=1e-5, atol=1e-6)


def test_gradient_points_out_of_the_obstacle() -> None:
    _, g = field([SQUARE]).penalty(torch.tensor([[0.05, 0.5], [0.5, 0.97]], dtype=torch.float64), 0.1)
    assert g is not None
    assert g[0, 0] > 0  # moving +x (deeper in) raises Z: descent goes −x, out through the near edge
    assert g[1, 1] < 0


def test_culling_keeps_far_obstacles_out_and_cost_bounded() -> None:
    # 400 unit boxes spread over a big map; a point sees only those within reach of its bucket
    boxes = [
        ConvexPolygon.rectangle(i * 3.0, j * 3.0, i * 3.0 + 1, j * 3.0 + 1)
        for i in range(20)
        for j in range(20)
    ]
    f = ObstacleField(boxes, (0.0, 0.0, 60.0, 60.0), bucket_m=2.0, reach_m=2.0, dtype=torch.float64)
    assert f.per_point <= 9  # bounded by the neighbourhood, not by the 400 obstacles
    ids = f.nearby(torch.tensor([[30.5, 30.5]], dtype=torch.float64))[0]
    near = {int(i) for i in ids if i >= 0}
    assert 10 * 20 + 10 in near  # the box at (30, 30)
    assert all(abs(boxes[i].bounds()[0] - 30) <= 6 for i in near)
    # culled and brute-force penalties agree up to what the far obstacles add: a far obstacle in line
    # with the point violates one edge inequality and adds at most σ(−0.5/T_o) (the AND neuron's floor)
    full = ObstacleField(boxes, (0.0, 0.0, 60.0, 60.0), bucket_m=100.0, reach_m=100.0, dtype=torch.float64)
    pts = torch.tensor(np.random.default_rng(1).uniform(0, 60, size=(200, 2)), dtype=torch.float64)
    z_culled, _ = f.penalty(pts, 0.05, with_grad=False)
    z_full, _ = full.penalty(pts, 0.05, with_grad=False)
    floor = 1 / (1 + math.exp(0.5 / OUTPUT_TEMPERATURE))
    in_line = 2 * 20  # a point is in line with at most one row and one column of boxes
    assert torch.all((z_full - z_culled).abs() <= in_line * floor * 1.01)
    assert torch.all(z_full >= z_culled - 1e-12)


def test_padded_edges_do_not_change_the_output() -> None:
    tri = ConvexPolygon([[0, 0], [1, 0], [0, 1]])
    alone = field([tri])
    mixed = field([tri, ConvexPolygon([[3, 3], [4, 3], [4.5, 3.5], [4, 4], [3, 4], [2.8, 3.5]])])
    pts = torch.tensor([[0.2, 0.2], [0.6, 0.6], [-0.1, 0.3]], dtype=torch.float64)
    for t in (0.5, 0.05):
        a, _ = alone.penalty(pts, t)
        b, _ = mixed.penalty(pts, t)
        assert torch.allclose(a, b, atol=1e-12)


def test_per_point_gather_matches_the_bucket_table() -> None:
    # a field whose per-bucket table would be too large gathers the rows per point through the obstacle
    # ids: the same values (up to summation order), the same hard test
    grid = [(float(i), float(j)) for i in range(-4, 4, 2) for j in range(-4, 4, 3)]
    polys = [ConvexPolygon.rectangle(x, y, x + 0.6, y + 0.4) for x, y in grid]
    hexagon = [[0.3, 3.0], [1.0, 3.0], [1.5, 3.5], [1.0, 4.0], [0.3, 4.0], [0.1, 3.5]]
    polys.append(ConvexPolygon(np.array(hexagon)))
    f = field(polys)
    pts = torch.tensor(np.random.default_rng(2).uniform(-5, 5, size=(300, 2)), dtype=torch.float64)
    z, g, inside = f.evaluate(pts, 0.1, slack_m=0.01)
    assert f.bucket_table
    f.bucket_table = False
    z2, g2, inside2 = f.evaluate(pts, 0.1, slack_m=0.01)
    assert g is not None and g2 is not None
    assert torch.allclose(z, z2, atol=1e-12) and torch.allclose(g, g2, atol=1e-9)
    assert torch.equal(inside, inside2) and torch.equal(f.inside_any(pts, slack_m=0.01), inside)


def test_axis_aligned_rectangles_take_the_box_path_with_the_same_values() -> None:
    # a field of axis-aligned rectangles only evaluates each (point, obstacle) pair from the four bounds;
    # the values, gradient and hard test are those of the general half-plane rows
    rng = np.random.default_rng(5)
    polys = random_rectangles(rng, 30)
    f = field(polys)
    assert f.sparse and f.box_pairs
    pts = torch.tensor(rng.uniform(-5, 5, size=(2000, 2)), dtype=torch.float64)
    for t in (0.5, 0.05, 0.005):
        z, g, inside = f.evaluate(pts, t, slack_m=0.01)
        f.box_pairs = False
        z2, g2, inside2 = f.evaluate(pts, t, slack_m=0.01)
        f.box_pairs = True
        assert g is not None and g2 is not None
        assert torch.allclose(z, z2, atol=1e-12) and torch.equal(inside, inside2)
        assert torch.allclose(g, g2, rtol=1e-9, atol=1e-9 * float(g2.abs().max()))
    # one polygon that is not an axis-aligned rectangle: the general rows
    assert not field([*polys, ConvexPolygon([[0, 0], [1, 0], [0, 1]])]).box_pairs


def test_the_temperature_cutoff_skips_only_pairs_it_proves_negligible() -> None:
    # rectangles and polygons with sharper corners (κ < 1/√2); the cutoff field against the exact one
    rng = np.random.default_rng(7)
    polys = random_rectangles(rng, 25)
    polys += [ConvexPolygon([[0, 0], [1, 0.1], [0.2, 0.9]]), Circle(-2.0, 1.0, 0.5).as_polygon(8)]
    bounds = (-5.0, -5.0, 5.0, 5.0)
    cutoff = 2e-4
    kw = {"bucket_m": 1.0, "reach_m": 2.0, "dtype": torch.float64, "pair_bucket_m": 0.25}
    exact = ObstacleField(polys, bounds, **kw)
    cut = ObstacleField(polys, bounds, cutoff_z=cutoff, **kw)
    pts = torch.tensor(rng.uniform(-5, 5, size=(4000, 2)), dtype=torch.float64)
    buckets = exact.pair_bucket(pts[:, 0], pts[:, 1])
    for t in (0.5, 0.1, 0.02, 0.004):
        # the pairs the cutoff skips at this temperature (the lists are the same, sorted by distance)
        near = (exact.pair_counts(t) - cut.pair_counts(t)).index_select(0, buckets).double()
        z0, g0, in0 = exact.evaluate(pts, t, slack_m=0.01)
        z1, g1, in1 = cut.evaluate(pts, t, slack_m=0.01)
        assert g0 is not None and g1 is not None
        assert torch.equal(in0, in1)  # the hard test sees every obstacle that touches the bucket
        assert torch.all(z0 >= z1 - 1e-12)  # only non-negative terms are dropped ...
        assert torch.all(z0 - z1 <= near * cutoff + 1e-12)  # ... each at most cutoff_z
        g_bound = near * cutoff * exact.edges / (4 * OUTPUT_TEMPERATURE * t)
        assert torch.all((g0 - g1).norm(dim=1) <= g_bound + 1e-9)
    # the worst case for a skipped pair: in line with a long edge, every other edge deeply satisfied
    wide = [ConvexPolygon.rectangle(-3.0, 0.0, 3.0, 1.0)]
    fine = {**kw, "pair_bucket_m": 0.05}
    exact_w, cut_w = ObstacleField(wide, bounds, **fine), ObstacleField(wide, bounds, cutoff_z=cutoff, **fine)
    line = torch.stack([torch.zeros(600), 1.0 + torch.linspace(0.0, 1.9, 600)], 1).double()
    for t in (0.2, 0.1, 0.05):
        z0, _ = exact_w.penalty(line, t, with_grad=False)
        z1, _ = cut_w.penalty(line, t, with_grad=False)
        assert float((z0 - z1).max()) <= cutoff
        assert bool((z1 == 0).any())  # some of them are skipped
    # a sharp temperature evaluates far fewer pairs than the softest
    soft = int(cut.pair_counts(0.5).index_select(0, buckets).sum())
    sharp = int(cut.pair_counts(0.004).index_select(0, buckets).sum())
    assert sharp < soft / 4
    with pytest.raises(ValueError, match="cutoff_z"):
        ObstacleField(polys, bounds, cutoff_z=0.6, **kw)
    with pytest.raises(ValueError, match="floor"):
        ObstacleField(polys, bounds, cutoff_z=1e-6, **kw)
