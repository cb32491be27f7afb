"""Reactive behaviours of the method (eqs. (4)-(6)) and the arbiter that picks one each control tick.

Used on board for the final approach to a goal, to step around an obstacle the route does not know, and
to keep driving safely when the robot has no route. Everything here is a pure function of a `Percept`
(what the range sensor sees, in the robot frame) and a `BehaviourConfig`; SI units throughout.

Notation (the method's): ξ is the steering command, applied here as the yaw rate ω in rad/s (so the gains
ρ_ξ and k_heading are in 1/s); φ is an obstacle's bearing relative to the heading, in (-π, π], positive to
the left; β = ±1 picks the side to turn to.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from robot_agent import kernels
from robot_agent.kinematics import wrap_angle, wrap_angles

FloatArray = npt.NDArray[np.float64]
BehaviourName = Literal["avoid", "turn", "approach", "arrived"]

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


@dataclass(frozen=True, eq=False, kw_only=True)
class Percept:
    """What the robot knows this tick, in its own frame (bearings relative to the heading, left positive).

    obstacle_distance_m / obstacle_bearing_rad: the nearest obstacle point (inf / 0 when none).
    goal_distance_m / goal_bearing_rad: the goal.
    ranges_m, angles_rad: (K,) the full scan, optional; a beam with no hit has range inf.
    """

    goal_distance_m: float
    goal_bearing_rad: float
    obstacle_distance_m: float = math.inf
    obstacle_bearing_rad: float = 0.0
    ranges_m: FloatArray | None = None
    angles_rad: FloatArray | None = None


@dataclass(frozen=True)
class BehaviourCommand:
    """The twist the arbiter chose and which behaviour produced it.

    side: the side of the goal bearing the robot is going around an obstacle on (+1 left, −1 right),
    0 when it is not going around one.
    """

    v_mps: float
    w_radps: float
    name: BehaviourName
    side: int = 0


_WRAPPED: dict[int, tuple[FloatArray, FloatArray]] = {}  # id(read-only beam angles) -> (them, wrapped)


def _wrapped_beams(angles: FloatArray) -> FloatArray:
    """`wrap_angles(angles)`, remembered for a read-only array (a sensor's beam layout, the same every
    scan: computed once per sensor rather than once per tick); other arrays are wrapped afresh."""
    if angles.flags.writeable:
        return wrap_angles(angles)
    hit = _WRAPPED.get(id(angles))
    if hit is not None and hit[0] is angles:
        return hit[1]
    if len(_WRAPPED) >= 1024:
        _WRAPPED.clear()
    wrapped = wrap_angles(angles)
    wrapped.flags.writeable = False
    _WRAPPED[id(angles)] = (angles, wrapped)  # holds `angles`: its id cannot be reused while cached
    return wrapped


def percept_from_scan(
    ranges_m: npt.ArrayLike,
    angles_rel_rad: npt.ArrayLike,
    goal_xy: tuple[float, float],
    pose: tuple[float, float, float],
    *,
    max_range_m: float = math.inf,
) -> Percept:
    """A `Percept` from one range scan and the goal in the map frame.

    ranges_m, angles_rel_rad: (K,) beam ranges and angles relative to the heading; beams at or beyond
    max_range_m (or non-finite) count as no hit. pose: (x_m, y_m, theta_rad) of the robot in the map.
    """
    ranges = np.asarray(ranges_m, dtype=np.float64).reshape(-1).copy()
    beams = angles_rel_rad
    if not (isinstance(beams, np.ndarray) and beams.dtype == np.float64 and beams.ndim == 1):
        beams = np.asarray(beams, dtype=np.float64).reshape(-1)  # (a view would be a new object per call)
    angles = _wrapped_beams(beams)
    if ranges.shape != angles.shape:
        raise ValueError(f"ranges {ranges.shape} and angles {angles.shape} differ in shape")
    ranges[~np.isfinite(ranges) | (ranges >= max_range_m)] = math.inf
    x_m, y_m, theta_rad = pose
    dx, dy = goal_xy[0] - x_m, goal_xy[1] - y_m
    obstacle_distance_m, obstacle_bearing_rad = math.inf, 0.0
    if ranges.size and np.isfinite(ranges).any():
        i = int(np.argmin(ranges))
        obstacle_distance_m, obstacle_bearing_rad = float(ranges[i]), float(angles[i])
    return Percept(
        goal_distance_m=math.hypot(dx, dy),
        goal_bearing_rad=wrap_angle(math.atan2(dy, dx) - theta_rad),
        obstacle_distance_m=obstacle_distance_m,
        obstacle_bearing_rad=obstacle_bearing_rad,
        ranges_m=ranges,
        angles_rad=angles,
    )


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


def _alignment(heading_error_rad: float, cfg: BehaviourConfig) -> float:
    """Forward-speed factor for a heading error: 1 when aligned, 0 from ±π/2 on (turn first)."""
    return max(math.cos(heading_error_rad), 0.0) if cfg.slow_when_misaligned else 1.0


def _clip_w(w_radps: float, cfg: BehaviourConfig) -> float:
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
    return obstacle_speed_cap_mps(obstacle_distance_m, cfg), _clip_w(xi, cfg)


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
    return v * _alignment(bearing, cfg), _clip_w(cfg.k_heading_per_s * bearing, cfg)


def _steer_to(heading_rad: float, v_limit_mps: float, cfg: BehaviourConfig) -> tuple[float, float]:
    """(v, ω) turning towards a relative heading at no more than v_limit_mps."""
    return v_limit_mps * _alignment(heading_rad, cfg), _clip_w(cfg.k_heading_per_s * heading_rad, cfg)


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
    return _steer_to(heading, _turn_speed_limit(goal_distance_m, clearance_ahead_m, cfg), cfg)


def _turn_speed_limit(goal_distance_m: float, clearance_ahead_m: float, cfg: BehaviourConfig) -> float:
    return min(
        cfg.v_tmax_mps, cfg.o_goal_per_s * goal_distance_m, obstacle_speed_cap_mps(clearance_ahead_m, cfg)
    )


def _obstacle_points(percept: Percept) -> tuple[FloatArray, FloatArray]:
    """(P,) distances and (P,) bearings of every obstacle point the percept holds (the scan, else the
    nearest obstacle)."""
    if percept.ranges_m is not None and percept.angles_rad is not None:
        d = np.asarray(percept.ranges_m, dtype=np.float64).reshape(-1)
        phi = np.asarray(percept.angles_rad, dtype=np.float64).reshape(-1)
        hit = np.isfinite(d)
        return d[hit], wrap_angles(phi[hit])
    if math.isfinite(percept.obstacle_distance_m):
        return np.array([percept.obstacle_distance_m]), np.array([wrap_angle(percept.obstacle_bearing_rad)])
    return np.empty(0), np.empty(0)


@functools.lru_cache(maxsize=8)
def _heading_grid(n: int) -> FloatArray:
    """(n,) evenly spaced headings over the circle, wrapped (read-only: shared by every call)."""
    grid = wrap_angles(np.linspace(-math.pi, math.pi, n, endpoint=False))
    grid.flags.writeable = False
    return grid


def free_heading_rad(percept: Percept, cfg: BehaviourConfig, *, side: int = 0) -> float | None:
    """The heading (relative to the robot) nearest the goal bearing whose swept path is clear of every scan
    point up to min(goal distance, lookahead); None when no candidate is clear.

    Candidates are `heading_candidates` evenly spaced headings plus the goal bearing itself, limited to
    the scan's field of view. The cost is |heading − goal bearing| + heading_change_weight·|heading|, so of
    two equally good sides the one the robot already faces wins. side (+1 / −1) keeps to headings left /
    right of the goal bearing while any of them is free (the arbiter's commitment to one way round).
    """
    d, phi = _obstacle_points(percept)
    goal_bearing = wrap_angle(percept.goal_bearing_rad)
    candidates = np.append(_heading_grid(cfg.heading_candidates), goal_bearing)
    if percept.angles_rad is not None and len(percept.angles_rad):
        angles = np.asarray(percept.angles_rad, dtype=np.float64)
        if np.ptp(angles) < 2.0 * math.pi * (1.0 - 1.0 / max(len(angles), 1)) - 1e-9:
            candidates = candidates[(candidates >= angles.min()) & (candidates <= angles.max())]
    if candidates.size == 0:
        return None
    length_m = min(percept.goal_distance_m, cfg.lookahead_m)
    # a point farther than the corridor's far corners lies in no candidate's corridor
    near = d <= math.hypot(length_m, cfg.corridor_half_width_m)
    d, phi = d[near], phi[near]
    free = kernels.corridors_free(d, phi, candidates, cfg.corridor_half_width_m, length_m)
    if not free.any():
        return None
    offset = wrap_angles(candidates - goal_bearing)
    if side != 0:
        on_side = free & (offset * side >= 0.0)
        if on_side.any():
            free = on_side
    cost = np.abs(offset) + cfg.heading_change_weight * np.abs(candidates)
    cost[~free] = np.inf
    return float(candidates[int(np.argmin(cost))])


def _side_of(heading_rad: float, goal_bearing_rad: float, side: int) -> int:
    """Which side of the goal bearing a heading lies on (+1 left, −1 right); `side` when on it."""
    offset = wrap_angle(heading_rad - goal_bearing_rad)
    return 1 if offset > 0.0 else -1 if offset < 0.0 else side


def arbitrate(percept: Percept, cfg: BehaviourConfig, *, side: int = 0) -> BehaviourCommand:
    """Pick this tick's behaviour and its twist, by priority; a pure function (see `BehaviourArbiter`).

    1. "arrived": within the goal tolerance, stop.
    2. "avoid" (eq. (4)): an obstacle point in the swept path ahead, nearer than d_danger and nearer
       than the goal. β turns away from it, or, with a full scan that shows a free heading, towards the
       side of that heading (and the speed falls with the heading error).
    3. "turn" (eq. (6)): the path towards the goal is blocked within min(goal distance, lookahead);
       with a full scan the robot steers to the free heading nearest the goal bearing
       (`free_heading_rad`), otherwise to the tangent heading on the goal's side of the nearest blocking
       point (`turn_heading_rad`).
    4. "approach" (eq. (5)) otherwise.

    side: keep going round on this side of the goal bearing (+1 left, −1 right, 0 free choice), as
    `free_heading_rad`; the command's `side` says which side was taken.
    """
    goal_distance_m = percept.goal_distance_m
    goal_bearing = wrap_angle(percept.goal_bearing_rad)
    if goal_distance_m <= cfg.goal_tolerance_m:
        return BehaviourCommand(0.0, 0.0, "arrived")

    d, phi = _obstacle_points(percept)
    half_width = cfg.corridor_half_width_m
    ahead = kernels.in_corridor(d, phi, 0.0, half_width, math.inf)
    clearance_ahead_m = float(d[ahead].min()) if ahead.any() else math.inf

    has_scan = percept.ranges_m is not None and percept.angles_rad is not None
    danger = ahead & (d < cfg.d_danger_m) & (d < goal_distance_m)
    if danger.any():
        i = int(np.flatnonzero(danger)[np.argmin(d[danger])])
        preferred_side = side if side != 0 else (1 if goal_bearing >= 0.0 else -1)
        free = free_heading_rad(percept, cfg, side=side) if has_scan else None
        if free is None:
            v, w = avoid_obstacle(float(d[i]), float(phi[i]), cfg, preferred_side=preferred_side)
            return BehaviourCommand(v, w, "avoid", side)
        # With an extended obstacle (a wall, a corner) the nearest point's side can point into more
        # obstacle and fight the turning behaviour (a deadlock in a corner): turn towards free space.
        v, w = avoid_obstacle(float(d[i]), float(phi[i]), cfg, side=1 if free >= 0.0 else -1)
        return BehaviourCommand(v * _alignment(free, cfg), w, "avoid", _side_of(free, goal_bearing, side))

    blocking = kernels.in_corridor(d, phi, goal_bearing, half_width, min(goal_distance_m, cfg.lookahead_m))
    if blocking.any():
        v_limit = _turn_speed_limit(goal_distance_m, clearance_ahead_m, cfg)
        heading = free_heading_rad(percept, cfg, side=side) if has_scan else None
        if heading is None:
            i = int(np.flatnonzero(blocking)[np.argmin(d[blocking])])
            heading = turn_heading_rad(goal_bearing, float(phi[i]), float(d[i]), cfg)
        v, w = _steer_to(heading, v_limit, cfg)
        return BehaviourCommand(v, w, "turn", _side_of(heading, goal_bearing, side))

    v, w = approach_target(goal_distance_m, goal_bearing, cfg, obstacle_distance_m=clearance_ahead_m)
    return BehaviourCommand(v, w, "approach")


class BehaviourArbiter:
    """`arbitrate` with memory of the way round: once the robot starts going round an obstacle on one side
    it keeps to that side until the goal direction is clear again, so it does not dither in front of a
    wide obstacle whose two sides look equally good."""

    def __init__(self, cfg: BehaviourConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else BehaviourConfig()
        self.side = 0

    def reset(self) -> None:
        """Forget the way round (a new goal)."""
        self.side = 0

    def step(self, percept: Percept) -> BehaviourCommand:
        """This tick's command (see `arbitrate`); remembers the side it took."""
        cmd = arbitrate(percept, self.cfg, side=self.side)
        self.side = cmd.side
        return cmd


__all__ = [
    "BehaviourArbiter",
    "BehaviourCommand",
    "BehaviourConfig",
    "BehaviourName",
    "Percept",
    "approach_target",
    "arbitrate",
    "avoid_obstacle",
    "free_heading_rad",
    "obstacle_speed_cap_mps",
    "percept_from_scan",
    "turn_heading_rad",
    "turn_to_target",
]
