"""Reactive behaviours of the method (eqs. (4)-(6)) and the arbiter that picks one each control tick.

Used on board for the final approach to a goal, to step around an obstacle the route does not know, and
to keep driving safely when the robot has no route. Everything here is a pure function of a `Percept`
(what the range sensor sees, in the robot frame, `percept`) and a `BehaviourConfig`; SI units
throughout. The behaviours themselves are in `steering`; this module chooses among them.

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
from robot_agent.percept import Percept, obstacle_points, percept_from_scan
from robot_agent.steering import (
    BehaviourConfig,
    alignment,
    approach_target,
    avoid_obstacle,
    obstacle_speed_cap_mps,
    steer_to,
    turn_heading_rad,
    turn_speed_limit,
    turn_to_target,
)

FloatArray = npt.NDArray[np.float64]
BehaviourName = Literal["avoid", "turn", "approach", "arrived"]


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
    d, phi = obstacle_points(percept)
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

    d, phi = obstacle_points(percept)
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
        return BehaviourCommand(v * alignment(free, cfg), w, "avoid", _side_of(free, goal_bearing, side))

    blocking = kernels.in_corridor(d, phi, goal_bearing, half_width, min(goal_distance_m, cfg.lookahead_m))
    if blocking.any():
        v_limit = turn_speed_limit(goal_distance_m, clearance_ahead_m, cfg)
        heading = free_heading_rad(percept, cfg, side=side) if has_scan else None
        if heading is None:
            i = int(np.flatnonzero(blocking)[np.argmin(d[blocking])])
            heading = turn_heading_rad(goal_bearing, float(phi[i]), float(d[i]), cfg)
        v, w = steer_to(heading, v_limit, cfg)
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
