"""The robot tick's compiled kernels (robot_agent.kernels) against their numpy twins: bit-equal results on
random inputs, and whole robots that drive, sense and decide exactly alike with either."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent import kernels
from robot_agent.agent import AgentConfig, RobotAgent
from robot_agent.fleet import spawn_starts
from robot_agent.world import SimWorld
from shared.codec import encode
from shared.geometry import Circle, ConvexPolygon, ObstacleSet
from shared.geometry.shapes import TOL_M
from shared.keys import Keys
from shared.maps.scenario import load_scenario
from shared.membus import MemoryBus
from shared.messages import FleetView, Route
from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(120)

SEEDS = st.integers(0, 2**32 - 1)


def _same(a: object, b: object) -> bool:
    """Bit-equal arrays or tuples of numbers (+0.0 and -0.0 count as equal, as in the arithmetic)."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(x == y for x, y in zip(a, b, strict=True))
    return bool(np.array_equal(np.asarray(a), np.asarray(b)))


def _boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    lo = rng.uniform(-6.0, 6.0, (n, 2))
    return np.concatenate([lo, lo + rng.uniform(0.05, 3.0, (n, 2))], axis=1)


@settings(max_examples=80, deadline=None)
@given(SEEDS, st.integers(0, 12), st.integers(0, 6), st.integers(1, 200))
def test_the_ray_cast_kernel_is_bit_equal_to_the_numpy_slab_and_disc_tests(
    seed: int, n_boxes: int, n_discs: int, beams: int
) -> None:
    rng = np.random.default_rng(seed)
    boxes = _boxes(rng, n_boxes)
    discs = np.concatenate([rng.uniform(-6, 6, (n_discs, 2)), rng.uniform(0.1, 1.0, (n_discs, 1))], axis=1)
    origin = (float(rng.uniform(-7, 7)), float(rng.uniform(-7, 7)))
    if rng.random() < 0.2 and n_boxes:  # exactly on a box side, with beams along the axes
        origin = (float(boxes[0, 0]), origin[1])
    angles = rng.uniform(-math.pi, math.pi, beams)
    if rng.random() < 0.3:
        angles[: min(4, beams)] = [0.0, math.pi / 2, -math.pi / 2, math.pi][: min(4, beams)]
    dx, dy = np.cos(angles), np.sin(angles)
    got = kernels.ray_cast_boxes_discs(origin, dx, dy, boxes, discs, 5.0, tol_m=TOL_M)
    want = kernels.numpy_ray_cast_boxes_discs(origin, dx, dy, boxes, discs, 5.0, tol_m=TOL_M)
    assert _same(got, want)
    # and the numpy twin is what the obstacle set itself answers
    shapes = [ConvexPolygon.rectangle(*b) for b in boxes] + [Circle(*c) for c in discs]
    if shapes:
        assert _same(want, ObstacleSet(shapes).ray_cast_unit(np.array(origin), dx, dy, 5.0))


@settings(max_examples=80, deadline=None)
@given(SEEDS, st.integers(0, 200), st.integers(1, 40))
def test_the_corridor_kernels_are_bit_equal_to_numpy(seed: int, points: int, candidates: int) -> None:
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.0, 5.0, points)
    phi = rng.uniform(-math.pi, math.pi, points)
    headings = rng.uniform(-math.pi, math.pi, candidates)
    half, length = float(rng.uniform(0.1, 0.6)), float(rng.choice([rng.uniform(0.1, 5.0), math.inf]))
    for h in headings[:5]:
        assert _same(
            kernels.in_corridor(d, phi, float(h), half, length),
            kernels.numpy_in_corridor(d, phi, float(h), half, length),
        )
    got = kernels.corridors_free(d, phi, headings, half, length)
    assert _same(got, kernels.numpy_corridors_free(d, phi, headings, half, length))
    assert got.dtype == np.bool_ and got.shape == (candidates,)


@settings(max_examples=80, deadline=None)
@given(SEEDS, st.integers(2, 60))
def test_the_projection_kernel_is_bit_equal_to_numpy(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    pts = np.cumsum(rng.uniform(-1.0, 1.0, (n, 2)), axis=0)
    if rng.random() < 0.3:
        pts[n // 2 :] = pts[: n - n // 2][::-1]  # a path that doubles back: ties between segments
    seg = np.diff(pts, axis=0)
    lens = np.linalg.norm(seg, axis=1)
    keep = lens > 1e-6
    seg, lens, starts = seg[keep], lens[keep], np.ascontiguousarray(pts[:-1][keep])
    if not len(lens):
        return
    dirs = seg / lens[:, None]
    lo = int(rng.integers(0, len(lens)))
    hi = int(rng.integers(lo + 1, len(lens) + 1))
    x, y = (float(v) for v in rng.uniform(pts.min(axis=0) - 1, pts.max(axis=0) + 1))
    got = kernels.project_on_segments(starts, dirs, lens, lo, hi, x, y)
    want = kernels.numpy_project_on_segments(starts, dirs, lens, lo, hi, x, y)
    assert _same(got, want)
    assert lo <= got[0] < hi


@settings(max_examples=80, deadline=None)
@given(SEEDS, st.integers(0, 150))
def test_the_map_probe_kernel_is_bit_equal_to_numpy(seed: int, points: int) -> None:
    rng = np.random.default_rng(seed)
    blocked = rng.random((int(rng.integers(1, 30)), int(rng.integers(1, 30)))) < 0.3
    res, ox, oy = float(rng.uniform(0.05, 0.5)), float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2))
    span = np.array([blocked.shape[1], blocked.shape[0]]) * res
    pts = np.array([ox, oy]) + rng.uniform(-0.2, 1.2, (points, 2)) * span
    a = rng.uniform(-math.pi, math.pi, points)
    dirs = np.stack([np.cos(a), np.sin(a)], axis=1)
    along = np.array([0.03, 0.08])
    ring = 0.05 * np.array([(math.cos(t), math.sin(t)) for t in np.arange(8) * (math.pi / 4)])
    got = kernels.on_blocked_cells(pts, dirs, along, ring, blocked, ox, oy, res)
    assert _same(got, kernels.numpy_on_blocked_cells(pts, dirs, along, ring, blocked, ox, oy, res))


def test_numpy_twins_stand_in_within_the_block_and_the_kernels_come_back() -> None:
    compiled = kernels.in_corridor
    with kernels.numpy_twins():
        assert kernels.in_corridor is kernels.numpy_in_corridor
        assert kernels.ray_cast_boxes_discs is kernels.numpy_ray_cast_boxes_discs
    assert kernels.in_corridor is compiled
    with pytest.raises(RuntimeError), kernels.numpy_twins():
        raise RuntimeError("a failing block still restores them")
    assert kernels.in_corridor is compiled


def test_the_world_casts_beams_into_boxes_other_shapes_and_robots_alike_with_either() -> None:
    scenario = load_scenario(ROOT / "scenarios" / "warehouse-small.toml")
    hidden = (
        ConvexPolygon([(3.0, 3.0), (4.0, 3.2), (3.4, 4.1)]),  # not a box: ray cast through numpy either way
        Circle(5.0, 4.0, 0.4),
    )
    world = SimWorld(scenario.grid, hidden)
    world.set_dynamic_discs([(4.0, 5.0, 0.3)])
    angles = np.linspace(-math.pi, math.pi, 180, endpoint=False)
    rng = np.random.default_rng(3)
    for x, y in rng.uniform(0.5, 8.0, (40, 2)):
        got = world.ray_cast((x, y), angles, 5.0)
        with kernels.numpy_twins():
            want = world.ray_cast((x, y), angles, 5.0)
        assert _same(got, want)
    # and both see the triangle: a beam from (2, 3.5) towards it stops at its west side
    hit = world.ray_cast((2.0, 3.5), np.array([0.0]), 5.0)[0]
    assert 1.0 < hit < 1.6


def _fleet(n: int) -> tuple[list[RobotAgent], MemoryBus]:
    scenario = load_scenario(ROOT / "scenarios" / "warehouse-small.toml")
    starts = spawn_starts(scenario, n)
    bus = MemoryBus()
    cfg = AgentConfig(rate_hz=10, pose_rate_hz=10, others_from="edge")
    agents = [
        RobotAgent(f"k{i}", scenario, bus.transport(), config=cfg, seed=i, start=starts[i]) for i in range(n)
    ]
    return agents, bus


def test_robots_drive_sense_and_decide_exactly_alike_with_the_kernels_or_their_twins() -> None:
    """Two identical fleets, one ticked with the compiled kernels and one with the numpy twins, each robot
    given the same path through the warehouse's shelves (obstacles to see, avoid and report): the same
    poses, modes and commands every tick."""
    fleets = [_fleet(4), _fleet(4)]
    keys = Keys("demo")
    now = time.time_ns()
    for agents, bus in fleets:
        for agent in agents:
            x, y, _ = agent.robot.pose
            waypoints = [(x, y), (x + 4.0, y + 0.5), (x + 4.0, y + 3.0), (x, y + 3.0)]
            route = Route(agent.robot_id, 1, now, 0, waypoints, released=4, lease_s=60.0, goal_id="g")
            bus.transport().put(keys.route(agent.robot_id), encode(route))
    view_key = keys.fleet_view()
    for _ in range(150):
        now += 100_000_000
        states = []
        for k, (agents, bus) in enumerate(fleets):
            rows = [(a.robot_id, *a.robot.pose, a.robot.params.radius_m) for a in agents]
            bus.transport().put(view_key, encode(FleetView(now, rows)))
            if k == 0:
                for a in agents:
                    a.tick(now)
            else:
                with kernels.numpy_twins():
                    for a in agents:
                        a.tick(now)
            states.append([(a.robot.pose, a.mode, a.last_command) for a in agents])
        assert states[0] == states[1]
    moved = [a.distance_m for a in fleets[0][0]]
    assert max(moved) > 1.0, moved  # they did drive: the comparison covered tracking and avoiding
