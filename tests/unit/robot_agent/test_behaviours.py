"""Reactive behaviours (eqs. (4)-(6)) and their arbitration."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.behaviours import (
    BehaviourArbiter,
    BehaviourConfig,
    Percept,
    approach_target,
    arbitrate,
    avoid_obstacle,
    free_heading_rad,
    obstacle_speed_cap_mps,
    percept_from_scan,
    turn_heading_rad,
    turn_to_target,
)
from robot_agent.kinematics import DiffDriveRobot, wrap_angles

CFG = BehaviourConfig()


@settings(max_examples=60, deadline=None)
@given(phi=st.floats(0.01, math.pi / 2 - 0.01), d=st.floats(0.5, 3.0))
def test_avoidance_turns_away_from_the_obstacle_side(phi: float, d: float) -> None:
    _, w_left_obstacle = avoid_obstacle(d, phi, CFG)
    _, w_right_obstacle = avoid_obstacle(d, -phi, CFG)
    assert w_left_obstacle < 0 < w_right_obstacle  # obstacle on the left -> turn right, and vice versa
    assert w_left_obstacle == pytest.approx(-w_right_obstacle)


def test_avoidance_follows_eq_4() -> None:
    cfg = BehaviourConfig(rho_xi_per_s=0.8, w_max_radps=10.0)
    for phi in (0.2, 0.7, 1.2):
        _, w = avoid_obstacle(1.0, phi, cfg)
        beta = -1.0  # φ > 0: the obstacle is on the left, turn right
        assert w == pytest.approx(-beta * 0.8 * (abs(phi) - math.pi / 2))
    # strongest for an obstacle dead ahead, zero at the side, ignored behind
    turns = [abs(avoid_obstacle(1.0, phi, cfg)[1]) for phi in (0.0, 0.5, 1.0, 1.5)]
    assert turns == sorted(turns, reverse=True)
    assert avoid_obstacle(1.0, math.pi / 2, cfg)[1] == 0.0
    assert avoid_obstacle(0.5, 2.5, cfg) == (cfg.v_max_mps, 0.0)
    # the tie at φ = 0 follows the preferred side
    assert avoid_obstacle(1.0, 0.0, cfg, preferred_side=-1)[1] < 0 < avoid_obstacle(1.0, 0.0, cfg)[1]


def test_speed_cap_decreases_as_the_obstacle_approaches() -> None:
    distances = np.linspace(3.0, CFG.d_stop_m, 50)
    caps = [obstacle_speed_cap_mps(float(d), CFG) for d in distances]
    assert all(a >= b for a, b in itertools.pairwise(caps))
    assert caps[0] == CFG.v_max_mps
    assert caps[-1] == pytest.approx(CFG.eps_mps)  # creeps at the stop distance
    assert obstacle_speed_cap_mps(CFG.d_stop_m - 0.01, CFG) == 0.0  # turn in place when closer
    assert obstacle_speed_cap_mps(math.inf, CFG) == CFG.v_max_mps
    assert obstacle_speed_cap_mps(math.nan, CFG) == 0.0
    assert avoid_obstacle(0.3, 0.2, CFG)[0] == 0.0


def test_approach_slows_near_the_goal_and_stops_at_tolerance() -> None:
    speeds = [approach_target(d, 0.0, CFG)[0] for d in (5.0, 1.0, 0.5, 0.2)]
    assert speeds[0] == CFG.v_max_mps
    assert speeds == sorted(speeds, reverse=True)
    assert speeds[-1] == pytest.approx(CFG.o_goal_per_s * 0.2)
    assert approach_target(CFG.goal_tolerance_m * 0.9, 0.5, CFG) == (0.0, 0.0)
    # turns towards the goal, and an obstacle ahead caps the speed
    assert approach_target(3.0, 0.4, CFG)[1] > 0 > approach_target(3.0, -0.4, CFG)[1]
    assert approach_target(3.0, 0.0, CFG, obstacle_distance_m=0.6)[0] == pytest.approx(
        obstacle_speed_cap_mps(0.6, CFG)
    )
    # a goal behind: turn in place first
    assert approach_target(3.0, 2.5, CFG)[0] == 0.0


def test_approach_drives_a_robot_to_its_goal() -> None:
    robot = DiffDriveRobot(0.0, 0.0, 2.0)
    goal = (3.0, -1.0)
    for _ in range(400):
        p = percept_from_scan([], [], goal, robot.pose)
        cmd = arbitrate(p, CFG)
        if cmd.name == "arrived":
            break
        robot.step(cmd.v_mps, cmd.w_radps, 0.05)
    assert cmd.name == "arrived"
    assert math.hypot(robot.x - goal[0], robot.y - goal[1]) <= CFG.goal_tolerance_m


@pytest.mark.parametrize("goal_side", [1.0, -1.0])
def test_turning_picks_the_goal_side(goal_side: float) -> None:
    # obstacle point nearly ahead; the goal lies a little to one side of it
    heading = turn_heading_rad(goal_side * 0.15, goal_side * 0.05, 1.0, CFG)
    assert heading * goal_side > 0.05  # steers past the obstacle on the goal's side
    v, w = turn_to_target(goal_side * 0.15, goal_side * 0.05, 1.0, CFG, goal_distance_m=3.0)
    assert w * goal_side > 0
    assert 0 < v <= CFG.v_tmax_mps
    # the goal on the other side of the same obstacle flips the choice
    assert turn_heading_rad(-goal_side * 0.15, goal_side * 0.05, 1.0, CFG) * goal_side < 0


def _box_scan(cx: float, cy: float, half: float, beams: int = 180) -> tuple[np.ndarray, np.ndarray]:
    """A robot at the origin facing +x sees an axis-aligned square box: (K,) ranges, (K,) angles."""
    angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    ranges = np.full(beams, np.inf)
    for i, a in enumerate(angles):
        c, s = math.cos(a), math.sin(a)
        t0, t1 = -math.inf, math.inf
        for o, dv, lo, hi in ((0.0, c, cx - half, cx + half), (0.0, s, cy - half, cy + half)):
            if abs(dv) < 1e-12:
                if not lo <= o <= hi:
                    t0, t1 = math.inf, -math.inf
                continue
            ta, tb = sorted(((lo - o) / dv, (hi - o) / dv))
            t0, t1 = max(t0, ta), min(t1, tb)
        if t0 <= t1 and t0 > 0:
            ranges[i] = t0
    return ranges, angles


@pytest.mark.parametrize("offset_y", [0.15, -0.15])
def test_turning_with_a_scan_picks_the_free_side_nearest_the_goal(offset_y: float) -> None:
    # a 0.6 m box 1.5 m ahead, shifted to one side; the goal straight ahead behind it
    ranges, angles = _box_scan(1.5, offset_y, 0.3)
    percept = percept_from_scan(ranges, angles, (4.0, 0.0), (0.0, 0.0, 0.0), max_range_m=5.0)
    heading = free_heading_rad(percept, CFG)
    assert heading is not None
    assert heading * offset_y < 0  # passes the box on its shorter side
    cmd = arbitrate(percept, CFG)
    assert cmd.name == "turn"
    assert cmd.w_radps * offset_y < 0
    assert cmd.v_mps <= CFG.v_tmax_mps


def test_arbitration_priorities() -> None:
    # arrived beats everything
    p = Percept(goal_distance_m=0.05, goal_bearing_rad=0.0, obstacle_distance_m=0.3, obstacle_bearing_rad=0.0)
    assert arbitrate(p, CFG).name == "arrived"
    # an obstacle close ahead, before the goal: avoid, turning away from it
    p = Percept(goal_distance_m=3.0, goal_bearing_rad=0.0, obstacle_distance_m=0.6, obstacle_bearing_rad=0.2)
    cmd = arbitrate(p, CFG)
    assert cmd.name == "avoid" and cmd.w_radps < 0
    # the same obstacle farther away blocks the goal direction: turn
    p = Percept(goal_distance_m=3.0, goal_bearing_rad=0.0, obstacle_distance_m=1.5, obstacle_bearing_rad=0.1)
    assert arbitrate(p, CFG).name == "turn"
    # an obstacle beside the path: approach
    p = Percept(goal_distance_m=3.0, goal_bearing_rad=0.0, obstacle_distance_m=0.5, obstacle_bearing_rad=1.4)
    cmd = arbitrate(p, CFG)
    assert cmd.name == "approach" and cmd.v_mps > 0
    # an obstacle behind the goal does not stop the final approach
    p = Percept(goal_distance_m=0.3, goal_bearing_rad=0.0, obstacle_distance_m=0.8, obstacle_bearing_rad=0.0)
    assert arbitrate(p, CFG).name == "approach"
    # an obstacle behind the robot is ignored
    p = Percept(goal_distance_m=3.0, goal_bearing_rad=0.0, obstacle_distance_m=0.3, obstacle_bearing_rad=3.0)
    cmd = arbitrate(p, CFG)
    assert cmd.name == "approach" and cmd.v_mps == CFG.v_max_mps
    # nothing sensed at all
    assert arbitrate(Percept(goal_distance_m=2.0, goal_bearing_rad=-0.3), CFG).name == "approach"


def test_percept_from_scan_frames() -> None:
    ranges = np.array([5.0, 2.0, 1.0, 5.0])
    angles = np.array([-1.0, 0.0, 0.5, 1.0])
    p = percept_from_scan(ranges, angles, (1.0, 2.0), (1.0, 1.0, math.pi / 2), max_range_m=5.0)
    assert p.goal_distance_m == pytest.approx(1.0)
    assert p.goal_bearing_rad == pytest.approx(0.0, abs=1e-12)  # the goal is straight ahead
    assert p.obstacle_distance_m == 1.0 and p.obstacle_bearing_rad == 0.5
    assert p.ranges_m is not None
    assert np.isinf(p.ranges_m[[0, 3]]).all()  # max-range beams are no hits
    empty = percept_from_scan(np.full(4, 5.0), angles, (0.0, 0.0), (1.0, 0.0, 0.0), max_range_m=5.0)
    assert math.isinf(empty.obstacle_distance_m)
    assert empty.goal_bearing_rad == pytest.approx(math.pi)


def test_robot_steps_around_an_unknown_box_to_its_goal() -> None:
    """Closed loop with an exact box scan: the arbiter reaches a goal behind a box without touching it."""
    box_c, half = (2.0, 0.05), 0.4
    robot = DiffDriveRobot(0.0, 0.0, 0.0)
    goal = (4.0, 0.0)
    names = set()
    for _ in range(1200):
        x, y, th = robot.pose
        ranges, angles_map = _box_scan(box_c[0] - x, box_c[1] - y, half, beams=90)
        ranges[ranges > 5.0] = np.inf
        percept = percept_from_scan(ranges, angles_map - th, goal, robot.pose, max_range_m=5.0)
        cmd = arbitrate(percept, CFG)
        names.add(cmd.name)
        if cmd.name == "arrived":
            break
        robot.step(cmd.v_mps, cmd.w_radps, 0.05)
        # clearance of the footprint to the box
        dx = max(abs(robot.x - box_c[0]) - half, 0.0)
        dy = max(abs(robot.y - box_c[1]) - half, 0.0)
        assert math.hypot(dx, dy) > robot.params.radius_m
    assert cmd.name == "arrived", names
    assert "turn" in names


def test_arbiter_keeps_its_way_round_a_wide_obstacle() -> None:
    # a wide wall straight ahead across the goal direction: both ends look alike
    ranges, angles = _box_scan(1.2, 0.0, 0.3, beams=180)
    wall = _box_scan(1.2, 0.0, 0.3)
    ranges = np.minimum(ranges, wall[0])
    for dy in np.linspace(-2.0, 2.0, 9):
        ranges = np.minimum(ranges, _box_scan(1.2, dy, 0.3, beams=180)[0])
    percept = percept_from_scan(ranges, angles, (4.0, 0.0), (0.0, 0.0, 0.0), max_range_m=5.0)
    free = arbitrate(percept, CFG)
    assert free.name in ("turn", "avoid") and free.side != 0
    for side in (1, -1):
        cmd = arbitrate(percept, CFG, side=side)
        assert cmd.side == side
        assert cmd.w_radps * side > 0  # turns towards the committed end of the wall
    arbiter = BehaviourArbiter(CFG)
    arbiter.side = -free.side
    assert arbiter.step(percept).side == -free.side  # the commitment wins over the free choice
    clear = percept_from_scan(np.full(180, 5.0), angles, (4.0, 0.0), (0.0, 0.0, 0.0), max_range_m=5.0)
    assert arbiter.step(clear).name == "approach" and arbiter.side == 0  # a clear goal ends it


def test_a_sensors_read_only_beam_angles_are_wrapped_once_and_the_same() -> None:
    beams = np.linspace(-math.pi, math.pi, 180, endpoint=False) + 0.3  # some beyond π: they need wrapping
    loose = beams.copy()
    beams.flags.writeable = False
    ranges = np.full(180, 2.0)
    first = percept_from_scan(ranges, beams, (5.0, 0.0), (0.0, 0.0, 0.0), max_range_m=5.0)
    again = percept_from_scan(ranges, beams, (5.0, 0.0), (0.0, 0.0, 0.0), max_range_m=5.0)
    fresh = percept_from_scan(ranges, loose, (5.0, 0.0), (0.0, 0.0, 0.0), max_range_m=5.0)
    assert first.angles_rad is again.angles_rad  # remembered for the read-only layout
    assert fresh.angles_rad is not first.angles_rad
    assert np.array_equal(first.angles_rad, wrap_angles(beams)) and np.array_equal(
        fresh.angles_rad, first.angles_rad
    )
    assert first.angles_rad.max() <= math.pi and first.angles_rad.min() > -math.pi
