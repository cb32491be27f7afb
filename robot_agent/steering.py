"""The method's reactive behaviours one by one (eqs. (4)-(6)): obstacle avoidance, target approaching
and target turning, each a (v, ω) from distances and bearings, with their tuning (`BehaviourConfig`).

Notation (the method's): ξ is the steering command, applied here as the yaw rate ω in rad/s (so the gains
ρ_ξ and k_heading are in 1/s); φ is an obstacle's bearing relative to the heading, in (-π, π], positive to
the left; β = ±1 picks the side to turn to. `behaviours.arbitrate` picks one of them each tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robot_agent.kinematics import wrap_angle

_HALF_PI = 0.5 * math.pi


@dataclass(frozen=True, kw_only=True)
class BehaviourConfig:
    """Tuning of the behaviours. Distances are from the robot centre to an obstacle surface point."""

    v_max_mps: float = 0.8  # approach speed limit (wheels allow 1.2 m/s straight)
    v_tmax_mps: float = 0.3  # speed limit while turning around an obstacle (eq. (6))
    w_max_radps: float = 1.5
    rho_xi_per_s: float = 1.2  # ρ_ξ, avoidance steering gain (eq. (4))
    rho_v: float = 0.5  # ρ_v, speed per metre of clearance beyond d_stop, raised to m (eq. (4))
    m_exp: float = 1.0  # m
    eps_mps: float = 0.05  # ε, creeping speed at d_stop
    d_stop_m: float = 0.40  # closer than this: no forward motion, turn in place (robot radius 0.25 m)
    d_danger_m: float = 0.90  # avoidance takes over for an obstacle this close in the path ahead
    o_goal_per_s: float = 0.6  # o_goal, approach speed per metre to the goal (eq. (5))
    k_heading_per_s: float = 2.0  # yaw rate per radian of heading error towards the goal / free heading
    goal_tolerance_m: float = 0.10
    corridor_half_width_m: float = 0.35  # half-width of the swept path checked for obstacles
    lookahead_m: float = 1.5  # how far ahead along the goal direction a blocking obstacle is looked for
    slow_when_misaligned: bool = True  # scale forward speed by max(cos(heading error), 0)
    heading_candidates: int = 72  # headings tried when searching a free direction in a full scan
    heading_change_weight: float = 0.25  # cost per radian of turning away from the current heading


def obstacle_speed_cap_mps(d_obstacle_m: float, cfg: BehaviourConfig) -> float:
    """Speed limit for an obstacle d_obstacle_m ahead (eq. (4), speed term, clearance reading).

    The method writes v = ρ_v / d_obstacle^m + ε. Read literally the speed grows without bound as the
    obstacle nears, which is unsafe and contradicts its purpose; we read it as proportional to the
    clearance beyond a stop distance: v = min(v_max, ρ_v·max(d − d_stop, 0)^m + ε). The speed falls to ε
    as d → d_stop, so the robot can still creep and turn away, and is 0 (turn in place) for d < d_stop.
    """
    if not d_obstacle_m >= cfg.d_stop_m:  # also catches NaN
        return 0.0
    if math.isinf(d_obstacle_m):
        return cfg.v_max_mps
    clearance_term = float((d_obstacle_m - cfg.d_stop_m) ** cfg.m_exp)
    return min(cfg.v_max_mps, cfg.rho_v * clearance_term + cfg.eps_mps)


def alignment(heading_error_rad: float, cfg: BehaviourConfig) -> float:
    """Forward-speed factor for a heading error: 1 when aligned, 0 from ±π/2 on (turn first)."""
    return max(math.cos(heading_error_rad), 0.0) if cfg.slow_when_misaligned else 1.0


def clip_w(w_radps: float, cfg: BehaviourConfig) -> float:
    """The yaw rate limited to ±w_max."""
    return max(-cfg.w_max_radps, min(cfg.w_max_radps, w_radps))


def avoid_obstacle(
    obstacle_distance_m: float,
    obstacle_bearing_rad: float,
    cfg: BehaviourConfig,
    *,
    preferred_side: int = 1,
    side: int | None = None,
) -> tuple[float, float]:
    """Obstacle avoidance (eq. (4)): (v_mps, w_radps) turning away from the obstacle.

    ξ = −β·ρ_ξ·(|φ| − π/2) with β = −sign(φ): an obstacle on the left (φ > 0) turns the robot right, and
    the turn is strongest for an obstacle dead ahead. Only obstacles in front (|φ| < π/2) count; one
    behind gives ξ = 0 and no speed limit. preferred_side (+1 left, −1 right) breaks the tie at φ = 0;
    `side` overrides β (the arbiter sets it to the side of free space when a full scan shows one).
    v is the speed cap of `obstacle_speed_cap_mps`.
    """
    phi = wrap_angle(obstacle_bearing_rad)
    if not (abs(phi) < _HALF_PI and obstacle_distance_m < math.inf):
        return cfg.v_max_mps, 0.0
    if side is not None:
        beta = 1.0 if side >= 0 else -1.0
    else:
        beta = -1.0 if phi > 0.0 else 1.0 if phi < 0.0 else (1.0 if preferred_side >= 0 else -1.0)
    xi = -beta * cfg.rho_xi_per_s * (abs(phi) - _HALF_PI)  # eq. (4)
    return obstacle_speed_cap_mps(obstacle_distance_m, cfg), clip_w(xi, cfg)


def approach_target(
    goal_distance_m: float,
    goal_bearing_rad: float,
    cfg: BehaviourConfig,
    *,
    obstacle_distance_m: float = math.inf,
) -> tuple[float, float]:
    """Target approaching (eq. (5)): (v_mps, w_radps) towards the goal.

    v = min(o_goal·d_goal, v_max, speed cap of the obstacle ahead) (times the alignment factor when
    `slow_when_misaligned`), ξ = k_heading·wrap(goal bearing). Stops within the goal tolerance.
    """
    if goal_distance_m <= cfg.goal_tolerance_m:
        return 0.0, 0.0
    bearing = wrap_angle(goal_bearing_rad)
    v = min(
        cfg.o_goal_per_s * goal_distance_m, cfg.v_max_mps, obstacle_speed_cap_mps(obstacle_distance_m, cfg)
    )
    return v * alignment(bearing, cfg), clip_w(cfg.k_heading_per_s * bearing, cfg)


def steer_to(heading_rad: float, v_limit_mps: float, cfg: BehaviourConfig) -> tuple[float, float]:
    """(v, ω) turning towards a relative heading at no more than v_limit_mps."""
    return v_limit_mps * alignment(heading_rad, cfg), clip_w(cfg.k_heading_per_s * heading_rad, cfg)


def turn_heading_rad(
    goal_bearing_rad: float, obstacle_bearing_rad: float, obstacle_distance_m: float, cfg: BehaviourConfig
) -> float:
    """Target turning's heading (eq. (6)) for one blocking obstacle point, relative to the robot heading.

    The side is the goal's side of the obstacle, sign(wrap(goal bearing − obstacle bearing)) (left on a
    tie); the heading is the tangent from the robot to a circle of radius `corridor_half_width_m` around
    the obstacle point on that side: obstacle bearing ± asin(min(1, half-width / d)).
    """
    side = 1.0 if wrap_angle(goal_bearing_rad - obstacle_bearing_rad) >= 0.0 else -1.0
    ratio = cfg.corridor_half_width_m / max(obstacle_distance_m, 1e-9)
    return wrap_angle(obstacle_bearing_rad + side * math.asin(min(1.0, ratio)))


def turn_to_target(
    goal_bearing_rad: float,
    obstacle_bearing_rad: float,
    obstacle_distance_m: float,
    cfg: BehaviourConfig,
    *,
    goal_distance_m: float = math.inf,
    clearance_ahead_m: float = math.inf,
) -> tuple[float, float]:
    """Target turning (eq. (6)): (v_mps, w_radps) around an obstacle that blocks the goal direction.

    Steers to `turn_heading_rad`; v = min(v_tmax, o_goal·d_goal, speed cap of the clearance ahead).
    """
    heading = turn_heading_rad(goal_bearing_rad, obstacle_bearing_rad, obstacle_distance_m, cfg)
    return steer_to(heading, turn_speed_limit(goal_distance_m, clearance_ahead_m, cfg), cfg)


def turn_speed_limit(goal_distance_m: float, clearance_ahead_m: float, cfg: BehaviourConfig) -> float:
    """Target turning's speed limit: min(v_tmax, o_goal·d_goal, speed cap of the clearance ahead)."""
    return min(
        cfg.v_tmax_mps, cfg.o_goal_per_s * goal_distance_m, obstacle_speed_cap_mps(clearance_ahead_m, cfg)
    )
