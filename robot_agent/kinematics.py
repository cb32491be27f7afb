"""Differential-drive kinematics of the method (eq. (3)), its wheel limits, and a ground-truth robot.

Pose p = [x, y, θ] in the map frame; ẋ = η·cos θ, ẏ = η·sin θ, θ̇ = υ (η linear, υ angular velocity).
The simulated robot saturates its wheels, applies the method's random perturbations to the commanded
velocities (white noise, slowly varying slip, actuation delay) and integrates the motion exactly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Below this yaw rate (rad/s) the arc is treated as a straight line.
_STRAIGHT_W_RADPS = 1e-9


@dataclass(frozen=True)
class DiffDriveParams:
    """Geometry and limits of a differential-drive robot (SI units)."""

    wheel_radius_m: float = 0.05
    axle_length_m: float = 0.40
    max_wheel_speed_radps: float = 24.0  # 1.2 m/s at the rim
    radius_m: float = 0.25  # footprint disc

    @property
    def max_speed_mps(self) -> float:
        """Largest straight-line speed the wheels allow."""
        return self.max_wheel_speed_radps * self.wheel_radius_m


def wrap_angle(angle_rad: float) -> float:
    """The angle wrapped to (-π, π]."""
    return math.pi - (math.pi - angle_rad) % (2.0 * math.pi)


def wrap_angles(angles_rad: npt.ArrayLike) -> FloatArray:
    """Element-wise `wrap_angle`: any shape in, the same shape out, values in (-π, π]."""
    a = np.asarray(angles_rad, dtype=np.float64)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def twist_to_wheels(v_mps: float, w_radps: float, params: DiffDriveParams) -> tuple[float, float]:
    """(left, right) wheel speeds in rad/s that realise the body twist (v, ω)."""
    half_axle_m = 0.5 * params.axle_length_m
    left_radps = (v_mps - w_radps * half_axle_m) / params.wheel_radius_m
    right_radps = (v_mps + w_radps * half_axle_m) / params.wheel_radius_m
    return left_radps, right_radps


def wheels_to_twist(left_radps: float, right_radps: float, params: DiffDriveParams) -> tuple[float, float]:
    """Body twist (v in m/s, ω in rad/s) of the given wheel speeds."""
    r = params.wheel_radius_m
    v_mps = 0.5 * r * (left_radps + right_radps)
    w_radps = r * (right_radps - left_radps) / params.axle_length_m
    return v_mps, w_radps


def limit_twist(v_mps: float, w_radps: float, params: DiffDriveParams) -> tuple[float, float]:
    """The twist with both wheels scaled by one factor so neither exceeds its limit.

    Scaling both wheels alike keeps the curvature ω / v, so the robot slows down along the same arc
    instead of leaving it.
    """
    left, right = twist_to_wheels(v_mps, w_radps, params)
    peak_radps = max(abs(left), abs(right))
    if peak_radps <= params.max_wheel_speed_radps:
        return v_mps, w_radps
    scale = params.max_wheel_speed_radps / peak_radps
    return v_mps * scale, w_radps * scale


def integrate_unicycle(
    x_m: float, y_m: float, theta_rad: float, v_mps: float, w_radps: float, dt_s: float
) -> tuple[float, float, float]:
    """Pose after driving the constant twist (v, ω) for dt_s: the exact solution of eq. (3).

    The robot moves along an arc of radius v/ω; its displacement is the chord of length
    2·(v/ω)·sin(ω·dt/2) in the direction θ + ω·dt/2 (a straight line for |ω| < 1e-9).
    Returns (x_m, y_m, theta_rad) with theta wrapped to (-π, π].
    """
    dtheta_rad = w_radps * dt_s
    if abs(w_radps) < _STRAIGHT_W_RADPS:
        chord_m = v_mps * dt_s
    else:
        chord_m = 2.0 * v_mps / w_radps * math.sin(0.5 * dtheta_rad)
    mid_rad = theta_rad + 0.5 * dtheta_rad
    return (
        x_m + chord_m * math.cos(mid_rad),
        y_m + chord_m * math.sin(mid_rad),
        wrap_angle(theta_rad + dtheta_rad),
    )


def integrate_unicycle_batch(
    poses: npt.ArrayLike, v_mps: npt.ArrayLike, w_radps: npt.ArrayLike, dt_s: float
) -> FloatArray:
    """Vectorised `integrate_unicycle` for N robots.

    poses: (N, 3) rows [x_m, y_m, theta_rad]; v_mps, w_radps: (N,) or scalars. Returns (N, 3).
    """
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    v = np.broadcast_to(np.asarray(v_mps, dtype=np.float64), p.shape[:1])
    w = np.broadcast_to(np.asarray(w_radps, dtype=np.float64), p.shape[:1])
    dtheta = w * dt_s
    straight = np.abs(w) < _STRAIGHT_W_RADPS
    safe_w = np.where(straight, 1.0, w)
    chord = np.where(straight, v * dt_s, 2.0 * v / safe_w * np.sin(0.5 * dtheta))
    mid = p[:, 2] + 0.5 * dtheta
    out = np.empty_like(p)
    out[:, 0] = p[:, 0] + chord * np.cos(mid)
    out[:, 1] = p[:, 1] + chord * np.sin(mid)
    out[:, 2] = wrap_angles(p[:, 2] + dtheta)
    return out


@dataclass(frozen=True)
class Perturbation:
    """Random perturbations on the commanded linear and angular velocities (the method's noise model).

    noise_v_mps, noise_w_radps: σ of white Gaussian noise added to v and ω at every step.
    slip_radps, slip_tau_s: stationary σ and correlation time of an Ornstein–Uhlenbeck disturbance on ω
    (wheel slip, uneven floor), slowly varying compared with the white noise.
    slip_v_frac: stationary σ of an OU disturbance on v as a fraction of v (same correlation time).
    delay_s: actuation delay; a command takes effect delay_s after it was issued.
    seed: seed of the numpy Generator (None: fresh entropy).
    """

    noise_v_mps: float = 0.0
    noise_w_radps: float = 0.0
    slip_radps: float = 0.0
    slip_tau_s: float = 1.0
    slip_v_frac: float = 0.0
    delay_s: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("noise_v_mps", "noise_w_radps", "slip_radps", "slip_v_frac", "delay_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (math.isfinite(self.slip_tau_s) and self.slip_tau_s > 0.0):
            raise ValueError(f"slip_tau_s must be finite and > 0, got {self.slip_tau_s}")


class Perturber:
    """State of a `Perturbation`: the delay FIFO, the OU slip states and the random generator."""

    def __init__(self, config: Perturbation | None = None) -> None:
        self.config = config if config is not None else Perturbation()
        self._rng = np.random.default_rng(self.config.seed)
        self._time_s = 0.0
        # Commands not yet in effect, oldest first: (effective time, v, ω).
        self._pending: deque[tuple[float, float, float]] = deque()
        self._active = (0.0, 0.0)  # the robot is at rest until its first command takes effect
        # The OU states start in their stationary distribution, so statistics hold from the first step.
        self.slip_w_radps = self.config.slip_radps * float(self._rng.standard_normal())
        self.slip_v_frac = self.config.slip_v_frac * float(self._rng.standard_normal())

    def apply(self, v_cmd_mps: float, w_cmd_radps: float, dt_s: float) -> tuple[float, float]:
        """The (v, ω) the robot actually drives during the next dt_s for this command.

        The delay is resolved on the step grid: the command active during a step is the newest one
        whose effective time is not after the step's start.
        """
        cfg = self.config
        self._pending.append((self._time_s + cfg.delay_s, v_cmd_mps, w_cmd_radps))
        # A small tolerance so a delay that is a multiple of dt lands on the intended step.
        while self._pending and self._pending[0][0] <= self._time_s + 1e-9 * max(1.0, dt_s):
            _, v, w = self._pending.popleft()
            self._active = (v, w)
        self._time_s += dt_s
        v_mps, w_radps = self._active

        # Always draw the same numbers, so one seed gives one noise sequence whatever is switched on.
        z = self._rng.standard_normal(4)
        # OU exact discretisation: s ← s·e^{−dt/τ} + σ·sqrt(1 − e^{−2dt/τ})·N(0, 1)
        decay = math.exp(-dt_s / cfg.slip_tau_s)
        spread = math.sqrt(max(0.0, 1.0 - decay * decay))
        self.slip_w_radps = self.slip_w_radps * decay + cfg.slip_radps * spread * float(z[0])
        self.slip_v_frac = self.slip_v_frac * decay + cfg.slip_v_frac * spread * float(z[1])

        v_actual_mps = v_mps * (1.0 + self.slip_v_frac) + cfg.noise_v_mps * float(z[2])
        w_actual_radps = w_radps + self.slip_w_radps + cfg.noise_w_radps * float(z[3])
        return v_actual_mps, w_actual_radps


class DiffDriveRobot:
    """A simulated differential-drive robot: the ground truth the sensors and the simulator see.

    State: x, y (m) and theta (rad) in the map frame, and the twist (v_mps, w_radps) it drove during the
    last step. Each `step` limits the commanded twist to the wheel limits, perturbs it and integrates
    eq. (3) exactly over the step.
    """

    def __init__(
        self,
        x: float = 0.0,
        y: float = 0.0,
        theta: float = 0.0,
        *,
        params: DiffDriveParams | None = None,
        perturbation: Perturbation | None = None,
    ) -> None:
        self.params = params if params is not None else DiffDriveParams()
        self.perturber = Perturber(perturbation)
        self.x = float(x)
        self.y = float(y)
        self.theta = wrap_angle(float(theta))
        self.v_mps = 0.0  # twist applied during the last step (after limits and perturbations)
        self.w_radps = 0.0
        self.time_s = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, theta_rad) in the map frame."""
        return self.x, self.y, self.theta

    @property
    def twist(self) -> tuple[float, float]:
        """(v_mps, w_radps) the robot drove during the last step."""
        return self.v_mps, self.w_radps

    def step(self, v_cmd_mps: float, w_cmd_radps: float, dt_s: float) -> tuple[float, float, float]:
        """Drive the command for dt_s seconds; returns the new pose (x_m, y_m, theta_rad)."""
        if not (dt_s >= 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        if not (math.isfinite(v_cmd_mps) and math.isfinite(w_cmd_radps)):
            raise ValueError(f"command must be finite, got v={v_cmd_mps}, w={w_cmd_radps}")
        v_lim, w_lim = limit_twist(v_cmd_mps, w_cmd_radps, self.params)
        self.v_mps, self.w_radps = self.perturber.apply(v_lim, w_lim, dt_s)
        self.x, self.y, self.theta = integrate_unicycle(
            self.x, self.y, self.theta, self.v_mps, self.w_radps, dt_s
        )
        self.time_s += dt_s
        return self.pose


__all__ = [
    "DiffDriveParams",
    "DiffDriveRobot",
    "Perturbation",
    "Perturber",
    "integrate_unicycle",
    "integrate_unicycle_batch",
    "limit_twist",
    "twist_to_wheels",
    "wheels_to_twist",
    "wrap_angle",
    "wrap_angles",
]
