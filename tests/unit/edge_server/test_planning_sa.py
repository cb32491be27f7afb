"""The `sa` planner: validity, quality against the exact optimum, batching, budgets and determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge_server.planning import PlanBudget, PlanFailure, PlanningWorld, PlanProblem, make_planner
from edge_server.planning.refine import refine_path
from shared.geometry import Circle
from shared.maps.grid import OccupancyGrid
from tests.support.paths import MOVINGAI as MAPS
from tests.support.paths import needs_maps


def grid_from(rows: list[str]) -> OccupancyGrid:
    """Rows as in a MovingAI file ('.' free, '@' blocked), row 0 first (y grows with the row)."""
    occ = np.array([[100 if ch == "@" else 0 for ch in row] for row in rows], dtype=np.int8)
    return OccupancyGrid(occ)


BOX = grid_from(
    ["..........", "..........", "....@@....", "....@@....", "....@@....", "..........", ".........."]
)


def test_goes_round_a_box_nearly_optimally() -> None:
    world = PlanningWorld(BOX)
    problem = PlanProblem((1.5, 3.5), (8.5, 3.5))
    exact = make_planner("visibility").plan(world, [problem])[0]
    result = make_planner("sa").plan(world, [problem], seed=1)[0]
    assert result.ok and world.path_valid(result.waypoints)
    assert result.length_m == pytest.approx(
        float(np.sum(np.linalg.norm(np.diff(result.waypoints, axis=0), axis=1)))
    )
    assert exact.length_m <= result.length_m <= 1.02 * exact.length_m
    assert result.waypoints[0].tolist() == [1.5, 3.5] and result.waypoints[-1].tolist() == [8.5, 3.5]
    # from an A* start alone (8-connected, so never optimal here) annealing shortens the path
    from_astar = make_planner("sa", initial=("astar",)).plan(world, [problem], seed=1)[0]
    assert from_astar.ok and world.path_valid(from_astar.waypoints)
    assert from_astar.length_m < from_astar.info["initial_length_m"]
    assert from_astar.length_m <= 1.02 * exact.length_m


def test_radius_keeps_clearance_from_a_circle_obstacle() -> None:
    free = OccupancyGrid(np.zeros((10, 12), dtype=np.int8))
    world = PlanningWorld(free, robot_radius_m=0.3, extra_obstacles=[Circle(6.0, 5.0, 1.5)])
    result = make_planner("sa").plan(world, [PlanProblem((1.0, 5.0), (11.0, 5.2))])[0]
    assert result.ok
    dense = np.concatenate(
        [np.linspace(a, b, 50) for a, b in zip(result.waypoints[:-1], result.waypoints[1:], strict=True)]
    )
    assert np.min(np.linalg.norm(dense - [6.0, 5.0], axis=1)) >= 1.5 + 0.3 - 1e-6


def test_deterministic_for_a_seed() -> None:
    world = PlanningWorld(BOX)
    problems = [PlanProblem((1.5, 3.5), (8.5, 3.5)), PlanProblem((0.5, 0.5), (9.5, 6.5))]
    a = make_planner("sa").plan(world, problems, seed=7)
    b = make_planner("sa").plan(world, problems, seed=7)
    for ra, rb in zip(a, b, strict=True):
        assert np.array_equal(ra.waypoints, rb.waypoints)


def test_failures_are_typed() -> None:
    walled = grid_from(["..@..", "..@..", "..@.."])
    world = PlanningWorld(walled)
    sa = make_planner("sa")
    no_path, start_blocked, goal_off_map = sa.plan(
        world,
        [
            PlanProblem((0.5, 0.5), (4.5, 0.5)),
            PlanProblem((2.5, 1.5), (0.5, 0.5)),
            PlanProblem((0.5, 0.5), (9.0, 9.0)),
        ],
    )
    assert (no_path.ok, no_path.failure) == (False, PlanFailure.NO_PATH)
    assert start_blocked.failure == PlanFailure.START_BLOCKED
    assert goal_off_map.failure == PlanFailure.GOAL_BLOCKED
    assert no_path.waypoints.shape == (0, 2) and math.isinf(no_path.length_m)


def test_cancel_and_budgets() -> None:
    world = PlanningWorld(BOX)
    problem = PlanProblem((1.5, 3.5), (8.5, 3.5))
    sa = make_planner("sa")
    cancelled = sa.plan(world, [problem], budget=PlanBudget(cancel=lambda: True))[0]
    assert cancelled.failure == PlanFailure.CANCELLED
    few = sa.plan(world, [problem], budget=PlanBudget(max_iterations=7))[0]
    assert few.ok and few.iterations == 7
    timed = sa.plan(world, [problem], budget=PlanBudget(time_budget_s=0.0))[0]
    assert timed.ok and timed.iterations == 0  # no time to anneal: the valid initial path comes back
    assert timed.info["source"] == "initial"


def test_refine_wraps_a_clipped_corner_and_never_passes_an_invalid_path() -> None:
    world = PlanningWorld(BOX)
    clipping = np.array([[1.5, 3.5], [8.5, 3.5]])  # straight through the box
    assert not world.path_valid(clipping)
    fixed = refine_path(world, clipping)
    assert fixed is not None and world.path_valid(fixed)
    assert len(fixed) > 2
    inside = np.array([[1.5, 3.5], [4.5, 3.5], [8.5, 3.5]])  # a waypoint inside the box is dropped first
    again = refine_path(world, inside)
    assert again is not None and world.path_valid(again)


def test_batch_gives_valid_paths_for_every_problem() -> None:
    world = PlanningWorld(BOX)
    rng = np.random.default_rng(3)
    free = [tuple(c) for c in np.argwhere(~world.blocked)[:, ::-1] + 0.5]
    pairs = [(free[i], free[j]) for i, j in rng.integers(0, len(free), size=(12, 2)) if i != j]
    results = make_planner("sa").plan(world, [PlanProblem(a, b) for a, b in pairs])
    exact = make_planner("visibility").plan(world, [PlanProblem(a, b) for a, b in pairs])
    for r, e in zip(results, exact, strict=True):
        assert r.ok and world.path_valid(r.waypoints)
        assert e.length_m - 1e-9 <= r.length_m <= 1.05 * e.length_m
        assert r.info["batch_size"] == len(pairs)


@needs_maps
def test_quality_on_a_movingai_sample() -> None:
    from shared.maps import load_movingai_map, load_movingai_scen

    world = PlanningWorld(load_movingai_map(MAPS / "random-32-32-10.map"))
    scen = load_movingai_scen(MAPS / "random-32-32-10-even-1.scen")[::9]
    problems = [PlanProblem(s.start_xy, s.goal_xy) for s in scen]
    sa = make_planner("sa").plan(world, problems)
    exact = make_planner("visibility").plan(world, problems)
    ratios = [r.length_m / e.length_m for r, e in zip(sa, exact, strict=True)]
    assert all(r.ok for r in sa)
    assert all(r >= 1 - 1e-9 for r in ratios)
    assert float(np.median(ratios)) <= 1.02
    # never longer than the 8-connected grid optimum the scenario file gives
    assert all(r.length_m <= s.optimal_length + 1e-6 for r, s in zip(sa, scen, strict=True))


def test_energy_gradient_matches_finite_differences() -> None:
    import torch

    world = PlanningWorld(BOX)
    sa = make_planner("sa", points=12, chains=1, dtype="float64")
    sa.plan(world, [PlanProblem((1.5, 3.5), (8.5, 3.5))], budget=PlanBudget(max_iterations=1))
    energy = sa.last_energy  # type: ignore[attr-defined]
    x = torch.stack([torch.linspace(1.5, 8.5, 12), 3.5 + 1.2 * torch.sin(torch.linspace(0, 3.14, 12))], -1)
    x = x.to(torch.float64)[None, None]
    for t_sig in (0.3, 0.05):
        _, g_len, g_pen = energy(x, t_sig)
        grad = (g_len + g_pen)[0, 0]
        eps = 1e-6
        for i in range(10):
            for d in range(2):
                xp, xm = x.clone(), x.clone()
                xp[0, 0, i + 1, d] += eps
                xm[0, 0, i + 1, d] -= eps
                fd = (energy(xp, t_sig)[0] - energy(xm, t_sig)[0]) / (2 * eps)
                assert float(grad[i, d]) == pytest.approx(float(fd), rel=1e-5, abs=1e-7)


def test_running_sum_preconditioner_and_bridge_match_the_second_difference_matrix() -> None:
    import torch

    from edge_server.planning.sa import _bridge, _solve_second_difference

    n, n_b = 9, torch.tensor([9, 4, 6])  # a batch padded to the longest path
    pos = torch.arange(1, n + 1)
    live = (pos[None] <= n_b[:, None])[:, None, :, None].double()
    lam = (pos[None].double() / (n_b[:, None] + 1).double())[:, None, :, None] * live
    g = torch.randn(3, 2, n, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * live
    y = _solve_second_difference(g, lam, pos.double()[:, None], live)
    for b, k in enumerate(n_b.tolist()):
        a = 2 * torch.eye(k, dtype=torch.float64) - torch.diag(torch.ones(k - 1, dtype=torch.float64), 1)
        a = a - torch.diag(torch.ones(k - 1, dtype=torch.float64), -1)
        assert torch.allclose(y[b, :, :k], torch.linalg.solve(a, g[b, :, :k]), atol=1e-12)
        assert not y[b, :, k:].any()  # the padding stays put
    # the bridge's covariance is A⁻¹ (here n_b = 4 of 9, sampled)
    draws = 100_000
    w = torch.randn(draws, 1, n + 1, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    end = torch.full((draws, 1, 1, 2), 4)
    live4 = (pos <= 4).double()[None, None, :, None]
    lam4 = (pos.double() / 5)[None, None, :, None] * live4
    noise = _bridge(w, lam4, end, live4)[:, 0, :, 0]
    assert not noise[:, 4:].any()
    cov = noise[:, :4].T @ noise[:, :4] / draws
    a4 = 2 * torch.eye(4, dtype=torch.float64) - torch.diag(torch.ones(3, dtype=torch.float64), 1)
    a4 = a4 - torch.diag(torch.ones(3, dtype=torch.float64), -1)
    assert torch.allclose(cov, torch.linalg.inv(a4), atol=0.03)


def test_pairwise_penalty_matches_the_padded_one() -> None:
    import torch

    world = PlanningWorld(BOX, robot_radius_m=0.2)
    from edge_server.planning.sa import SimulatedAnnealingPlanner

    # without the temperature cutoff, which only the pairs apply
    field = SimulatedAnnealingPlanner(cutoff_z=None).obstacle_field(world)
    points = torch.rand(4000, 2, generator=torch.Generator().manual_seed(2)) * torch.tensor([10.0, 7.0])
    for t in (0.5, 0.05, 0.005):
        field.sparse = False
        z0, g0, in0 = field.evaluate(points, t, slack_m=0.02)
        field.sparse = True
        z1, g1, in1 = field.evaluate(points, t, slack_m=0.02)
        assert g0 is not None and g1 is not None
        assert torch.allclose(z0, z1, atol=1e-6) and torch.equal(in0, in1)
        assert torch.allclose(g0, g1, rtol=1e-4, atol=1e-4 * float(g0.abs().max()))


def test_a_batch_of_mixed_path_sizes_anneals_each_with_its_own_points() -> None:
    world = PlanningWorld(BOX)
    short, long = PlanProblem((1.5, 3.5), (3.5, 3.5)), PlanProblem((0.5, 0.5), (9.5, 6.5))
    from edge_server.planning.sa import SimulatedAnnealingPlanner

    sa2 = SimulatedAnnealingPlanner(initial=("astar",), min_points=4)
    initial = sa2.initial_paths(world, [short, long])
    sizes = [sa2.points_for(world, paths) for paths in initial]
    assert sizes[0] < sizes[1]
    best, _, _ = sa2.anneal(world, initial, PlanBudget(max_iterations=40), 0)
    assert [None if p is None else len(p) for p in best] == sizes
    together = sa2.plan(world, [short, long], seed=4)
    alone = [sa2.plan(world, [p], seed=4)[0] for p in (short, long)]
    for r, a in zip(together, alone, strict=True):
        assert r.ok and world.path_valid(r.waypoints) and a.ok
        assert r.length_m <= 1.05 * a.length_m and a.length_m <= 1.05 * r.length_m


def test_energy_gradient_of_a_mixed_size_batch_matches_finite_differences() -> None:
    # a batch of paths of different sizes evaluates its penalty on the compact (unpadded) samples; the
    # gradient still matches F's finite differences, and the padding's points get none
    import torch

    world = PlanningWorld(BOX)
    sa = make_planner("sa", initial=("astar",), min_points=4, chains=2, dtype="float64")
    problems = [PlanProblem((1.5, 3.5), (3.5, 3.5)), PlanProblem((0.5, 0.5), (9.5, 6.5))]
    initial = sa.initial_paths(world, problems)  # type: ignore[attr-defined]
    sizes = [sa.points_for(world, p) for p in initial]  # type: ignore[attr-defined]
    assert sizes[0] < sizes[1]
    sa.anneal(world, initial, PlanBudget(max_iterations=1), 0)  # type: ignore[attr-defined]
    energy = sa.last_energy  # type: ignore[attr-defined]
    m = max(sizes)
    gen = torch.Generator().manual_seed(3)
    x = torch.zeros(2, 2, m, 2, dtype=torch.float64)
    for b, (p, k) in enumerate(zip(problems, sizes, strict=True)):
        line = torch.stack(
            [torch.linspace(p.start[0], p.goal[0], k), torch.linspace(p.start[1], p.goal[1], k)], -1
        )
        x[b, :, :k] = line.to(torch.float64)
        x[b, :, 1 : k - 1] += 0.3 * torch.randn(2, k - 2, 2, generator=gen, dtype=torch.float64)
        x[b, :, k:] = x[b, :, k - 1 : k]
    for t_sig in (0.3, 0.05):
        _, g_len, g_pen = energy(x, t_sig)
        grad = g_len + g_pen
        assert not grad[0, :, sizes[0] - 2 :].any()  # the short path's goal and padding are fixed
        eps = 1e-6
        for b, k in enumerate(sizes):
            for i in range(0, k - 2, max(1, (k - 2) // 4)):
                for d in range(2):
                    xp, xm = x.clone(), x.clone()
                    xp[b, 1, i + 1, d] += eps
                    xm[b, 1, i + 1, d] -= eps
                    fd = (energy(xp, t_sig)[0][b, 1] - energy(xm, t_sig)[0][b, 1]) / (2 * eps)
                    assert float(grad[b, 1, i, d]) == pytest.approx(float(fd), rel=1e-5, abs=1e-7)


def test_a_batch_is_deterministic_for_its_seed() -> None:
    world = PlanningWorld(BOX)
    problems = [
        PlanProblem((1.5, 3.5), (8.5, 3.5)),
        PlanProblem((0.5, 0.5), (9.5, 6.5)),
        PlanProblem((2.5, 0.5), (3.5, 6.5)),
    ]
    runs = [make_planner("sa").plan(world, problems, seed=7) for _ in range(2)]
    for a, b in zip(*runs, strict=True):
        assert a.ok and b.ok and world.path_valid(a.waypoints)
        assert np.array_equal(a.waypoints, b.waypoints)


def test_sa_gives_way_between_iterations_and_the_wait_is_not_its_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the edge's loop holds the planner while it repairs a blocked route: `give_way` is called once per
    # iteration, and the seconds it blocks do not count against the time budget. The annealer's clock
    # jumps by the wait (a fake clock: the test does not depend on how fast the host is)
    import time
    import types

    from edge_server.planning import sa_anneal

    jumped = [0.0]
    clock = types.SimpleNamespace(perf_counter=lambda: time.perf_counter() + jumped[0])
    monkeypatch.setattr(sa_anneal, "time", clock)
    world = PlanningWorld(BOX)
    calls: list[float] = []

    def give_way() -> float:
        if len(calls) == 5:  # one long wait, far longer than the whole time budget
            jumped[0] += 1000.0
            calls.append(1000.0)
            return 1000.0
        calls.append(0.0)
        return 0.0

    budget = PlanBudget(max_iterations=40, time_budget_s=60.0, give_way=give_way)
    [res] = make_planner("sa").plan(world, [PlanProblem((0.5, 0.5), (9.5, 6.5))], budget=budget)
    assert res.ok and res.iterations == 40  # not cut short by the wait
    assert len(calls) == 40 + 3  # each iteration, and before the initial paths, the annealing and the finish
