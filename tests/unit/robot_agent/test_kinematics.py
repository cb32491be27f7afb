"""Kinematics (eq. (3)): exact integration, wheel conversions and limits, and the perturbation model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.kinematics import (
    DiffDriveParams,
    DiffDriveRobot,
    Perturbation,
    Perturber,
    integrate_unicycle,
    integrate_unicycle_batch,
    limit_twist,
    twist_to_wheels,
    wheels_to_twist,
    wrap_angle,
)

PARAMS = DiffDriveParams()
speeds = st.floats(-1.5, 1.5, allow_nan=False)
yaw_rates = st.floats(-3.0, 3.0, allow_nan=False)
angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-50.0, 50.0, allow_nan=False)


def test_wrap_angle_range() -> None:
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-7.0) == pytest.approx(-7.0 + 2 * math.pi)


@settings(max_examples=60, deadline=None)
@given(
    x0=coords,
    y0=coords,
    th0=angles,
    v=st.floats(0.05, 1.5),
    w=st.floats(0.05, 3.0),
    sign=st.sampled_from([-1.0, 1.0]),
)
def test_constant_twist_draws_a_circle_of_radius_v_over_w(
    x0: float, y0: float, th0: float, v: float, w: float, sign: float
) -> None:
    w *= sign
    radius = v / abs(w)
    # the centre lies on the robot's left for ω > 0, on its right for ω < 0
    cx = x0 - (v / w) * math.sin(th0)
    cy = y0 + (v / w) * math.cos(th0)
    robot = DiffDriveRobot(x0, y0, th0, params=DiffDriveParams(max_wheel_speed_radps=1e6))
    for _ in range(200):
        x, y, _th = robot.step(v, w, 0.05)
        assert math.hypot(x - cx, y - cy) == pytest.approx(radius, rel=1e-9, abs=1e-9)
    # the heading is tangent to the circle
    assert robot.theta == pytest.approx(wrap_angle(th0 + w * 200 * 0.05), abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(x0=coords, y0=coords, th0=angles, v=speeds)
def test_zero_yaw_rate_is_a_straight_line(x0: float, y0: float, th0: float, v: float) -> None:
    x, y, th = integrate_unicycle(x0, y0, th0, v, 0.0, 2.0)
    assert x == pytest.approx(x0 + 2.0 * v * math.cos(th0), abs=1e-12)
    assert y == pytest.approx(y0 + 2.0 * v * math.sin(th0), abs=1e-12)
    assert th == pytest.approx(wrap_angle(th0))


def test_arc_is_continuous_at_the_straight_line_limit() -> None:
    straight = integrate_unicycle(0.0, 0.0, 0.3, 1.0, 0.0, 1.0)
    nearly = integrate_unicycle(0.0, 0.0, 0.3, 1.0, 1e-7, 1.0)
    assert np.allclose(straight, nearly, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(v=speeds, w=yaw_rates)
def test_wheels_twist_round_trip(v: float, w: float) -> None:
    left, right = twist_to_wheels(v, w, PARAMS)
    v2, w2 = wheels_to_twist(left, right, PARAMS)
    assert v2 == pytest.approx(v, abs=1e-12)
    assert w2 == pytest.approx(w, abs=1e-12)


def test_wheel_speeds_of_known_twists() -> None:
    assert twist_to_wheels(1.0, 0.0, PARAMS) == pytest.approx((20.0, 20.0))
    # turning in place at 1 rad/s: the rims move at ±0.2 m/s
    assert twist_to_wheels(0.0, 1.0, PARAMS) == pytest.approx((-4.0, 4.0))


@settings(max_examples=100, deadline=None)
@given(v=st.floats(-5.0, 5.0), w=st.floats(-20.0, 20.0))
def test_limit_twist_keeps_curvature_and_respects_wheel_limits(v: float, w: float) -> None:
    v2, w2 = limit_twist(v, w, PARAMS)
    left, right = twist_to_wheels(v2, w2, PARAMS)
    assert max(abs(left), abs(right)) <= PARAMS.max_wheel_speed_radps * (1 + 1e-12)
    # the same direction in the (v, ω) plane: one common scale factor in (0, 1]
    assert v2 * w == pytest.approx(w2 * v, abs=1e-9)
    assert abs(v2) <= abs(v) + 1e-12 and abs(w2) <= abs(w) + 1e-12
    assert v2 * v >= 0 and w2 * w >= 0
    left0, right0 = twist_to_wheels(v, w, PARAMS)
    if max(abs(left0), abs(right0)) <= PARAMS.max_wheel_speed_radps:
        assert (v2, w2) == (v, w)


@settings(max_examples=60, deadline=None)
@given(x0=coords, y0=coords, th0=angles, v=speeds, w=yaw_rates, n=st.integers(2, 50))
def test_n_small_steps_equal_one_big_step(
    x0: float, y0: float, th0: float, v: float, w: float, n: int
) -> None:
    total_s = 1.7
    big = integrate_unicycle(x0, y0, th0, v, w, total_s)
    pose = (x0, y0, th0)
    for _ in range(n):
        pose = integrate_unicycle(pose[0], pose[1], pose[2], v, w, total_s / n)
    assert pose[0] == pytest.approx(big[0], abs=1e-9)
    assert pose[1] == pytest.approx(big[1], abs=1e-9)
    assert abs(wrap_angle(pose[2] - big[2])) < 1e-9


def test_batch_integration_matches_the_scalar_one() -> None:
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-5, 5, 100), rng.uniform(-5, 5, 100), rng.uniform(-3, 3, 100)])
    v = rng.uniform(-1, 1, 100)
    w = rng.uniform(-2, 2, 100)
    w[:10] = 0.0
    out = integrate_unicycle_batch(poses, v, w, 0.3)
    assert out.shape == (100, 3)
    for i in range(100):
        x, y, th = poses[i]
        assert np.allclose(out[i], integrate_unicycle(x, y, th, v[i], w[i], 0.3), atol=1e-12)


def test_ou_slip_has_the_configured_stationary_std_and_correlation() -> None:
    sigma, tau, dt = 0.3, 1.0, 0.05
    perturber = Perturber(Perturbation(slip_radps=sigma, slip_tau_s=tau, seed=7))
    n = 200_000  # 10,000 s, 10,000 correlation times
    w = np.array([perturber.apply(0.0, 0.0, dt)[1] for _ in range(n)])
    assert np.std(w) == pytest.approx(sigma, rel=0.05)
    assert abs(np.mean(w)) < 0.03
    for lag_s in (0.5, 1.0, 2.0):
        k = round(lag_s / dt)
        rho = np.corrcoef(w[:-k], w[k:])[0, 1]
        assert rho == pytest.approx(math.exp(-lag_s / tau), abs=0.04)


def test_white_noise_std() -> None:
    perturber = Perturber(Perturbation(noise_v_mps=0.05, noise_w_radps=0.1, seed=1))
    out = np.array([perturber.apply(0.5, 0.2, 0.05) for _ in range(20_000)])
    assert out[:, 0].mean() == pytest.approx(0.5, abs=0.003)
    assert out[:, 0].std() == pytest.approx(0.05, rel=0.05)
    assert out[:, 1].std() == pytest.approx(0.1, rel=0.05)
    # white: no correlation between neighbouring steps
    assert abs(np.corrcoef(out[:-1, 1], out[1:, 1])[0, 1]) < 0.03


def test_delay_shifts_the_response_by_delay_s() -> None:
    dt, delay = 0.05, 0.25
    commands = [(0.0, 0.0)] * 3 + [(0.5, 1.0)] * 5 + [(0.2, -0.4)] * 10
    prompt = Perturber(Perturbation())
    late = Perturber(Perturbation(delay_s=delay))
    out_prompt = [prompt.apply(v, w, dt) for v, w in commands]
    out_late = [late.apply(v, w, dt) for v, w in commands]
    k = round(delay / dt)
    assert out_prompt == commands
    assert out_late[:k] == [(0.0, 0.0)] * k  # at rest until the first command arrives
    assert out_late[k:] == out_prompt[: len(commands) - k]


def test_same_seed_same_trajectory_and_different_seed_differs() -> None:
    pert = Perturbation(noise_v_mps=0.05, noise_w_radps=0.1, slip_radps=0.3, slip_v_frac=0.1, delay_s=0.1)

    def run(seed: int) -> list[tuple[float, float, float]]:
        robot = DiffDriveRobot(1.0, 2.0, 0.5, perturbation=Perturbation(**{**pert.__dict__, "seed": seed}))
        return [robot.step(0.6, 0.3 * math.sin(0.1 * k), 0.05) for k in range(300)]

    assert run(11) == run(11)
    assert run(11) != run(12)


def test_robot_step_limits_wheels_and_reports_the_applied_twist() -> None:
    robot = DiffDriveRobot()
    robot.step(5.0, 0.0, 0.1)
    assert robot.twist == pytest.approx((PARAMS.max_speed_mps, 0.0))
    assert robot.pose == pytest.approx((0.12, 0.0, 0.0))
    with pytest.raises(ValueError):
        robot.step(math.nan, 0.0, 0.1)


def test_invalid_perturbation_is_rejected() -> None:
    with pytest.raises(ValueError):
        Perturbation(slip_tau_s=0.0)
    with pytest.raises(ValueError):
        Perturbation(noise_v_mps=-1.0)
