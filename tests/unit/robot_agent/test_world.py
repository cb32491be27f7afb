"""Ground-truth world (ray casts, collisions, clearance) and the range sensor's scans and sightings."""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np
import pytest

from robot_agent.behaviours import BehaviourArbiter, percept_from_scan
from robot_agent.kinematics import DiffDriveRobot, Perturbation
from robot_agent.sensor import RangeSensor
from robot_agent.world import SimWorld
from shared.geometry.shapes import Circle, ConvexPolygon
from shared.maps.grid import OCCUPIED, UNKNOWN, OccupancyGrid
from shared.messages import Sightings

BOX = ConvexPolygon.rectangle(2.0, -0.5, 3.0, 0.5)  # its near face 2 m ahead of the origin along +x
DISC = Circle(0.0, 4.0, 1.0)  # its near point 3 m from the origin along +y


def test_ray_cast_against_a_box_and_a_circle() -> None:
    world = SimWorld(None, [BOX, DISC])
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.atan2(0.5, 2.0)])
    ranges = world.ray_cast((0.0, 0.0), angles, 10.0)
    assert ranges[0] == pytest.approx(2.0)
    assert ranges[1] == pytest.approx(3.0)
    assert np.isinf(ranges[2]) and np.isinf(ranges[3])
    assert ranges[4] == pytest.approx(math.hypot(2.0, 0.5))  # grazing the box corner
    # out of range
    assert np.isinf(world.ray_cast((0.0, 0.0), [0.0, math.pi / 2], 1.5)).all()


def test_dynamic_obstacles_are_seen_and_replaced() -> None:
    world = SimWorld(None, [BOX])
    world.set_dynamic([Circle(1.0, 0.0, 0.25)])
    assert world.ray_cast((0.0, 0.0), [0.0], 5.0)[0] == pytest.approx(0.75)
    assert world.collides(0.0, 0.0, 0.8)
    world.set_dynamic([])
    assert world.ray_cast((0.0, 0.0), [0.0], 5.0)[0] == pytest.approx(2.0)
    assert not world.collides(0.0, 0.0, 0.8)


def test_collides_and_clearance() -> None:
    world = SimWorld(None, [BOX, DISC])
    assert world.clearance(0.0, 0.0) == pytest.approx(2.0)
    assert world.clearance(2.5, 0.0) == pytest.approx(-0.5)  # inside the box
    assert world.clearance(0.0, 2.5) == pytest.approx(0.5)
    assert not world.collides(1.7, 0.0, 0.25)
    assert world.collides(1.8, 0.0, 0.25)
    assert not world.collides(1.75, 0.0, 0.25)  # touching is no collision
    assert world.clearance(1.0, 2.9) == pytest.approx(math.hypot(1.0, 1.1) - 1.0)
    assert not world.collides(1.0, 2.9, 0.25) and world.collides(1.0, 2.9, 0.5)
    assert world.collides(0.0, 2.8, 0.25)
    assert math.isinf(SimWorld(None).clearance(1.0, 1.0))
    assert not SimWorld(None).collides(1.0, 1.0, 10.0)


def _grid(occupancy: np.ndarray, resolution_m: float = 0.5) -> OccupancyGrid:
    return OccupancyGrid(
        occupancy.astype(np.int8), resolution_m=resolution_m, origin_x_m=-1.0, origin_y_m=-2.0
    )


def test_grid_cells_and_map_edges_are_obstacles() -> None:
    occ = np.zeros((8, 10), dtype=np.int8)  # 5 m x 4 m from (-1, -2)
    occ[4, 6] = OCCUPIED  # cell [2, 2.5] x [0, 0.5]
    occ[0, 0] = UNKNOWN  # unknown counts as blocked
    world = SimWorld(_grid(occ))
    assert len(world.map_obstacles) == 2
    assert world.ray_cast((0.0, 0.25), [0.0], 10.0)[0] == pytest.approx(2.0)
    assert world.collides(-0.8, -1.8, 0.1)
    # the map edges: x in [-1, 4], y in [-2, 2]
    assert world.clearance(0.0, 1.5) == pytest.approx(0.5)
    assert world.collides(0.0, 1.8, 0.25)
    assert world.collides(10.0, 0.0, 0.1)  # outside the map
    assert world.clearance(5.0, 0.0) == pytest.approx(-1.0)
    assert (world.ray_cast((10.0, 0.0), [0.0, 1.0], 5.0) == 0.0).all()


def test_scan_in_an_empty_bounded_grid_hits_the_borders() -> None:
    world = SimWorld(_grid(np.zeros((8, 10))))  # x in [-1, 4], y in [-2, 2]
    sensor = RangeSensor(beams=4, noise_m=0.0, max_range_m=10.0)
    angles, ranges = sensor.scan(world, 0.0, 0.0, 0.0)
    assert angles == pytest.approx([-math.pi, -math.pi / 2, 0.0, math.pi / 2])
    assert ranges == pytest.approx([1.0, 2.0, 4.0, 2.0])
    # every beam of a full scan ends on the border rectangle
    sensor = RangeSensor(beams=64, noise_m=0.0, max_range_m=10.0)
    angles, ranges = sensor.scan(world, 1.0, 0.5, 0.7)
    assert (ranges < 10.0).all()
    x = 1.0 + ranges * np.cos(angles + 0.7)
    y = 0.5 + ranges * np.sin(angles + 0.7)
    on_edge = np.minimum.reduce([np.abs(x + 1.0), np.abs(x - 4.0), np.abs(y + 2.0), np.abs(y - 2.0)])
    assert on_edge.max() < 1e-6


def test_sightings_hits_lie_on_surfaces_and_free_ends_at_max_range() -> None:
    world = SimWorld(None, [BOX, DISC])
    sensor = RangeSensor(beams=360, max_range_m=5.0, noise_m=0.01, seed=4)
    pose = (0.2, 0.1, 0.4)
    angles, ranges = sensor.scan(world, *pose)
    assert angles.shape == ranges.shape == (360,)
    assert ((ranges >= 0.0) & (ranges <= 5.0)).all()
    msg = sensor.to_sightings("r1", 7, 123, *pose, angles, ranges)
    assert (msg.robot_id, msg.seq, msg.stamp_ns) == ("r1", 7, 123)
    assert (msg.origin_x_m, msg.origin_y_m) == (0.2, 0.1)
    hits = np.array(msg.hits)
    ends = np.array(msg.free_ends)
    assert len(hits) + len(ends) == 360
    assert len(hits) > 20
    surface = np.minimum(np.abs(BOX.signed_distance(hits)), np.abs(DISC.signed_distance(hits)))
    assert surface.max() < 5 * 0.01 + 1e-3  # within 5 σ of noise plus the mm rounding
    assert np.hypot(ends[:, 0] - 0.2, ends[:, 1] - 0.1) == pytest.approx(5.0, abs=1e-3)
    # coordinates are whole millimetres, and the message survives the wire
    assert np.allclose(hits * 1000, np.round(hits * 1000), atol=1e-6)
    wire = msgspec.msgpack.encode(msg)
    assert msgspec.msgpack.decode(wire, type=Sightings) == msg


def test_scan_noise_and_seed() -> None:
    world = SimWorld(None, [BOX])
    a = RangeSensor(beams=32, noise_m=0.05, seed=1).scan(world, 0.0, 0.0, 0.0)[1]
    b = RangeSensor(beams=32, noise_m=0.05, seed=1).scan(world, 0.0, 0.0, 0.0)[1]
    c = RangeSensor(beams=32, noise_m=0.05, seed=2).scan(world, 0.0, 0.0, 0.0)[1]
    assert (a == b).all() and not (a == c).all()
    assert a[16] != 2.0 and a[16] == pytest.approx(2.0, abs=0.25)  # beam 16 points straight ahead
    assert a[0] == 5.0  # pointing backwards: nothing within range, exactly max_range_m


def test_limited_field_of_view() -> None:
    sensor = RangeSensor(beams=5, fov_rad=math.pi / 2)
    assert sensor.angles_rel_rad == pytest.approx([-math.pi / 4, -math.pi / 8, 0.0, math.pi / 8, math.pi / 4])
    with pytest.raises(ValueError):
        RangeSensor(beams=0)


def test_scan_is_fast_enough_for_a_fleet() -> None:
    rng = np.random.default_rng(0)
    occ = np.zeros((48, 80), dtype=np.int8)
    for row in range(4, 44, 6):  # shelves with cross aisles, 0.25 m cells: a 20 m x 12 m floor
        occ[row : row + 2, 5:75] = OCCUPIED
        occ[row : row + 2, 30:33] = 0
    occ[rng.random(occ.shape) < 0.05] = OCCUPIED
    world = SimWorld(OccupancyGrid(occ, resolution_m=0.25))
    world.set_dynamic([Circle(float(x), float(y), 0.25) for x, y in rng.uniform(1.0, 11.0, (6, 2))])
    sensor = RangeSensor(seed=0)
    poses = rng.uniform([0.5, 0.5, -3.0], [19.5, 11.5, 3.0], (50, 3))
    start = time.perf_counter()
    for x, y, th in poses:
        sensor.scan(world, x, y, th)
    per_scan_s = (time.perf_counter() - start) / len(poses)
    assert per_scan_s < 0.010  # 20 Hz x 5 robots on one core needs < 10 ms


def test_behaviours_step_around_a_hidden_obstacle_with_the_sensor() -> None:
    """Closed loop: sensor scans of the world feed the arbiter; the robot reaches a goal behind a box
    that is not on the map, never touching it or the map edge."""
    world = SimWorld(_grid(np.zeros((8, 12))), [ConvexPolygon.rectangle(1.5, -0.6, 2.3, 0.5)])
    sensor = RangeSensor(seed=3)
    robot = DiffDriveRobot(0.0, 0.0, 0.0, perturbation=Perturbation(noise_w_radps=0.05, seed=3))
    arbiter = BehaviourArbiter()
    goal = (4.0, 0.0)
    names = set()
    for _ in range(1000):
        angles, ranges = sensor.scan(world, *robot.pose)
        percept = percept_from_scan(ranges, angles, goal, robot.pose, max_range_m=sensor.max_range_m)
        cmd = arbiter.step(percept)
        names.add(cmd.name)
        if cmd.name == "arrived":
            break
        robot.step(cmd.v_mps, cmd.w_radps, 0.05)
        assert not world.collides(robot.x, robot.y, robot.params.radius_m)
    assert cmd.name == "arrived", names
    assert "turn" in names or "avoid" in names


def test_moving_discs_are_the_same_obstacles_as_circles() -> None:
    rng = np.random.default_rng(4)
    as_discs, as_circles = SimWorld(None, [BOX]), SimWorld(None, [BOX])
    for _ in range(20):
        discs = np.column_stack([rng.uniform(-4, 4, (5, 2)), rng.uniform(0.1, 0.6, 5)])
        as_discs.set_dynamic_discs(discs)
        as_circles.set_dynamic([Circle(*map(float, row)) for row in discs])
        origin = rng.uniform(-4, 4, 2)
        angles = np.linspace(-math.pi, math.pi, 181)
        assert np.array_equal(
            as_discs.ray_cast(origin, angles, 5.0), as_circles.ray_cast(origin, angles, 5.0)
        )
        x, y = map(float, origin)
        assert as_discs.clearance(x, y) == as_circles.clearance(x, y)
        assert as_discs.collides(x, y, 0.3) == as_circles.collides(x, y, 0.3)
    assert as_discs.dynamic_obstacles == as_circles.dynamic_obstacles
    with pytest.raises(ValueError, match="radii > 0"):
        as_discs.set_dynamic_discs([(0.0, 0.0, 0.0)])
    as_discs.set_dynamic_discs(np.zeros((0, 3)))
    assert not as_discs.dynamic_obstacles


def test_the_cell_bounds_never_change_a_collision_answer() -> None:
    rng = np.random.default_rng(7)
    occ = np.where(rng.random((40, 60)) < 0.08, OCCUPIED, 0).astype(np.int8)
    world = SimWorld(OccupancyGrid(occ, resolution_m=0.25), [ConvexPolygon.rectangle(3.0, 3.0, 3.4, 3.3)])
    assert world.cell_bounds
    pts = np.column_stack([rng.uniform(-0.5, 15.5, 4000), rng.uniform(-0.5, 10.5, 4000)])
    radii = rng.uniform(0.05, 0.6, 4000)
    fast = [world.collides(float(x), float(y), float(r)) for (x, y), r in zip(pts, radii, strict=True)]
    world.cell_bounds = False  # the exact search alone
    exact = [world.collides(float(x), float(y), float(r)) for (x, y), r in zip(pts, radii, strict=True)]
    assert fast == exact and 0 < sum(exact) < len(exact)
