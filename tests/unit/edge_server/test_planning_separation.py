"""Time-aware separation from other robots' routes: the penalty, its gradient, and `sa` keeping apart."""

from __future__ import annotations

import numpy as np
import torch

from edge_server.planning import PlanningWorld, PlanProblem, make_planner
from edge_server.planning.separation import AvoidTable, TimedPath, arrival_times_s, conflicts
from shared.maps.grid import OccupancyGrid

# robot 1 drives (1, 6) -> (11, 6) at 0.5 m/s: it is at the crossing (6, 6) at t = 10 s
ROUTE_1 = TimedPath(np.array([[1.0, 6.0], [11.0, 6.0]]), speed_mps=0.5, start_s=0.0, radius_m=1.0)


_ROOM = np.zeros((8, 12), dtype=np.int8)
_ROOM[2:5, 4:6] = 100  # a 2 x 3 box: the plain problem bends round it, so its annealing does something
BOX_ROOM = OccupancyGrid(_ROOM)


def table(*routes: TimedPath) -> AvoidTable:
    return AvoidTable([routes], dtype=torch.float64)


def test_positions_interpolate_and_hold_at_both_ends() -> None:
    late = TimedPath(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]), speed_mps=1.0, start_s=1.0)
    t = torch.tensor([[0.0, 1.0, 2.0, 3.5, 5.0, 9.0]], dtype=torch.float64)
    got = table(late).positions_at(t)[0, 0].numpy()
    want = np.array([[0, 0], [0, 0], [1, 0], [2, 0.5], [2, 2], [2, 2]], dtype=float)
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(late.position_at(t[0].numpy()), want, atol=1e-12)


def test_penalty_needs_the_same_place_at_the_same_time() -> None:
    crossing = torch.tensor([[[6.0, 6.0], [6.0, 6.0], [6.0, 6.0]]], dtype=torch.float64)
    # at the crossing 20 s after robot 1 passed it (it waits at its goal, 5 m away), 10 s before it
    # passes (it is still 5 m off), and at the same time as robot 1; then the same for a late start
    late_start = TimedPath(ROUTE_1.waypoints, speed_mps=0.5, start_s=30.0, radius_m=1.0)
    pen, grad, near = table(ROUTE_1).penalty(crossing, torch.tensor([[30.0, 0.0, 10.0]]).double(), 0.2)
    assert float(pen[0, 0]) < 1e-6 and float(pen[0, 1]) < 1e-6
    assert float(pen[0, 2]) > 0.99
    assert near[0].tolist() == [False, False, True]
    pen_late, _, _ = table(late_start).penalty(crossing, torch.tensor([[10.0, 30.0, 40.0]]).double(), 0.2)
    assert float(pen_late[0, 0]) < 1e-6 and float(pen_late[0, 2]) > 0.99
    assert torch.isfinite(grad).all()  # at d = 0 exactly the direction is taken as 0, never NaN


def test_padding_robots_never_penalise() -> None:
    padded = AvoidTable([(ROUTE_1,), ()], dtype=torch.float64)
    pts = torch.tensor([[[6.0, 6.0]], [[6.0, 6.0]]], dtype=torch.float64)
    pen, grad, near = padded.penalty(pts, torch.full((2, 1), 10.0, dtype=torch.float64), 0.2)
    assert float(pen[0, 0]) > 0.99
    assert float(pen[1, 0]) == 0.0 and float(grad[1].abs().max()) == 0.0 and not bool(near[1, 0])


def test_gradient_matches_finite_differences() -> None:
    other = TimedPath(np.array([[0.0, 0.0], [4.0, 1.0], [4.0, 5.0]]), speed_mps=0.8, radius_m=1.2)
    second = TimedPath(np.array([[5.0, 0.0], [0.0, 3.0]]), speed_mps=0.4, start_s=2.0, radius_m=0.9)
    avoid = table(other, second)
    gen = torch.Generator().manual_seed(0)
    times = torch.rand(1, 40, generator=gen, dtype=torch.float64) * 12.0
    near = avoid.positions_at(times)[0, 0]  # points around robot 1's position at their time
    pts = (near + 1.5 * (torch.rand(40, 2, generator=gen, dtype=torch.float64) - 0.5))[None]
    for t_sig in (0.5, 0.1):
        pen, grad, _ = avoid.penalty(pts, times, t_sig)
        eps = 1e-6
        for d in range(2):
            dp = torch.zeros_like(pts)
            dp[..., d] = eps
            up, down = avoid.penalty(pts + dp, times, t_sig)[0], avoid.penalty(pts - dp, times, t_sig)[0]
            fd = (up - down) / (2 * eps)  # each point's penalty depends on that point only
            np.testing.assert_allclose(grad[..., d].numpy(), fd.numpy(), rtol=1e-5, atol=1e-7)
        assert float(pen.max()) > 0.1  # the check is not vacuous: some points are close


def test_arrival_times_follow_the_arc_length() -> None:
    xs = torch.tensor([[[0.0, 0.0], [3.0, 4.0], [3.0, 6.0]]], dtype=torch.float64)
    np.testing.assert_allclose(arrival_times_s(xs, torch.tensor([0.5])).numpy(), [[0.0, 10.0, 14.0]])


def distance_at_common_times(path: np.ndarray, speed_mps: float, other: TimedPath) -> np.ndarray:
    """Distance between this robot on `path` and the other robot, every 50 ms while both drive."""
    own = TimedPath(path, speed_mps=speed_mps, radius_m=0.0)
    t = np.arange(0.0, min(own.knot_times_s()[-1], other.knot_times_s()[-1]), 0.05)
    gap: np.ndarray = np.linalg.norm(own.position_at(t) - other.position_at(t), axis=1)
    return gap


def test_sa_keeps_a_crossing_robot_apart_in_time() -> None:
    world = PlanningWorld(OccupancyGrid(np.zeros((12, 12), dtype=np.int8)))
    # robot 2 drives (6, 1) -> (6, 11) at 0.5 m/s: straight, it meets robot 1 at (6, 6) at t = 10 s
    plain = PlanProblem((6.0, 1.0), (6.0, 11.0), speed_mps=0.5)
    apart = PlanProblem((6.0, 1.0), (6.0, 11.0), avoid=(ROUTE_1,), speed_mps=0.5)
    without, with_avoid = make_planner("sa").plan(world, [plain, apart], seed=3)
    assert without.ok and with_avoid.ok and world.path_valid(with_avoid.waypoints)
    assert np.min(distance_at_common_times(without.waypoints, 0.5, ROUTE_1)) < ROUTE_1.radius_m
    assert np.min(distance_at_common_times(with_avoid.waypoints, 0.5, ROUTE_1)) >= ROUTE_1.radius_m
    assert conflicts(with_avoid.waypoints, [ROUTE_1], speed_mps=0.5, step_s=0.05) == 0
    assert with_avoid.info["separation_conflicts"] == 0
    assert with_avoid.length_m > without.length_m  # it pays for the separation with a detour
    again = make_planner("sa").plan(world, [plain, apart], seed=3)[1]
    assert np.array_equal(again.waypoints, with_avoid.waypoints)  # deterministic for a seed


def test_avoid_leaves_other_problems_of_the_batch_unchanged() -> None:
    # a problem without `avoid` sees padding robots that add exactly zero: its path is bit-identical
    world = PlanningWorld(BOX_ROOM)
    plain = PlanProblem((1.5, 3.5), (10.5, 4.5))
    crossing = PlanProblem((6.0, 0.5), (6.0, 7.5))
    apart = PlanProblem((6.0, 0.5), (6.0, 7.5), avoid=(ROUTE_1,))
    base = make_planner("sa").plan(world, [plain, crossing], seed=5)
    mixed = make_planner("sa").plan(world, [plain, apart], seed=5)
    assert base[0].ok and np.array_equal(base[0].waypoints, mixed[0].waypoints)
    assert "separation_conflicts" not in base[1].info and "separation_conflicts" in mixed[1].info
