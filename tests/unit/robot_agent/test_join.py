"""A new route is joined where the robot is (robot_agent.pilot.join_route), not driven from the stale
pose the edge planned it from."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_agent.kinematics import DiffDriveRobot, Perturbation
from robot_agent.pilot import Pilot, PilotConfig, join_route

NO_SCAN = (np.zeros(0), np.zeros(0))


def test_a_robot_past_the_routes_start_drives_from_where_it_is() -> None:
    route = [(0.0, 0.0), (2.0, 0.0), (2.0, 3.0)]
    joined = join_route(route, (0.4, 0.03), window_m=1.5, lateral_m=0.1)
    assert joined is not None
    points, segment, s_m = joined
    assert points == [(0.4, 0.03), (2.0, 0.0), (2.0, 3.0)]
    assert segment == 0 and s_m == pytest.approx(0.4)


def test_a_corner_already_passed_is_not_driven_back_to() -> None:
    # the edge planned from (0, 0); the robot is 0.1 m past the corner at (0.3, 0), on the next leg
    route = [(0.0, 0.0), (0.3, 0.0), (0.3, -3.0)]
    points, segment, s_m = join_route(route, (0.31, -0.1), window_m=1.5, lateral_m=0.1) or ([], -1, 0)
    assert points == [(0.31, -0.1), (0.3, -3.0)]
    assert segment == 1 and s_m == pytest.approx(0.4)


def test_a_route_the_robot_is_not_on_is_driven_as_planned() -> None:
    route = [(0.0, 0.0), (2.0, 0.0), (2.0, 3.0)]
    assert join_route(route, (0.5, 0.3), window_m=1.5, lateral_m=0.1) is None  # too far to the side
    assert join_route(route, (2.0, 1.0), window_m=1.5, lateral_m=0.1) is None  # beyond the window
    assert join_route([(0.0, 0.0)], (0.0, 0.0), window_m=1.5, lateral_m=0.1) is None


def test_the_pilot_reports_the_routes_own_segments_and_arc_length() -> None:
    pilot = Pilot()
    pilot.set_path([(0.0, 0.0), (0.3, 0.0), (0.3, -3.0)], here=(0.3, -0.5))
    assert pilot.path is not None and pilot.path.length_m == pytest.approx(2.5)
    cmd = pilot.step((0.3, -0.5, -math.pi / 2), *NO_SCAN, max_range_m=4.0, time_s=0.0)
    assert cmd.segment == 1
    assert cmd.s_m == pytest.approx(0.8, abs=1e-6)
    # without `here` (or with joining off) the route is driven from its first point
    pilot.set_path([(0.0, 0.0), (0.3, 0.0), (0.3, -3.0)])
    assert pilot.path is not None and pilot.path.length_m == pytest.approx(3.3)
    off = Pilot(config=PilotConfig(join_lateral_m=0.0))
    off.set_path([(0.0, 0.0), (0.3, 0.0), (0.3, -3.0)], here=(0.3, -0.5))
    assert off.path is not None and off.path.length_m == pytest.approx(3.3)


def _worst(route: list[tuple[float, float]], pose: tuple[float, float, float], join: bool) -> float:
    """The worst lateral deviation the pilot counts while tracking `route` from `pose`, joined where
    the robot is or driven from the route's first point."""
    pilot = Pilot(config=PilotConfig(join_lateral_m=0.1 if join else 0.0))
    robot = DiffDriveRobot(perturbation=Perturbation(), x=pose[0], y=pose[1], theta=pose[2])
    pilot.set_path(route, here=pose[:2])
    worst = 0.0
    for k in range(400):
        cmd = pilot.step(robot.pose, *NO_SCAN, max_range_m=4.0, time_s=0.05 * k)
        if cmd.done:
            break
        if cmd.lateral_dev_m is not None:
            worst = max(worst, abs(cmd.lateral_dev_m))
        robot.step(cmd.v_mps, cmd.w_radps, 0.05)
    assert cmd.done, "the robot reaches the route's end"
    return worst


@pytest.mark.parametrize(
    "route, pose",
    [
        # planned from 0.34 m back; the robot has turned the corner and is on the next leg
        ([(0.0, 0.0), (0.3, 0.0), (0.3, -3.0)], (0.34, -0.1, -1.2)),
        # planned before the robot passed a hairpin 0.15 m from the start
        ([(0.0, 0.0), (0.15, 0.0), (-2.0, 0.4)], (0.22, 0.02, 2.9)),
    ],
)
def test_joining_a_route_past_a_corner_costs_less_tracking_error(
    route: list[tuple[float, float]], pose: tuple[float, float, float]
) -> None:
    joined, planned = _worst(route, pose, True), _worst(route, pose, False)
    assert joined < 0.75 * planned


def test_a_route_that_comes_back_past_the_robot_is_joined_where_it_comes_back() -> None:
    # planned from a wall's margin: out 0.15 m, then back past the start along the wall
    route = [(0.0, 0.0), (0.0, 0.15), (-0.05, 0.0), (-3.0, -0.2)]
    points, segment, _ = join_route(route, (0.0, 0.0), window_m=1.5, lateral_m=0.1) or ([], -1, 0)
    assert segment == 2 and points == [(0.0, 0.0), (-3.0, -0.2)]
