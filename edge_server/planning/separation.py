"""Time-aware separation from other robots' routes: a soft penalty for the `sa` energy.

Another robot's planned route is a `TimedPath`: waypoints it follows at a constant speed from a start
offset, holding at its first waypoint before and at its last after. A point of this robot's path that it
reaches at time t (arc length to the point / its speed, from now) is penalised by a smooth bump
σ((r − d)/T) of its distance d to where the other robot is at t, r the two robots' radii plus a margin:
≈ 1 inside the disc of radius r, ≈ 0 outside, in the same units as the obstacle penalty Z. Two routes
that cross are penalised only when both robots reach the crossing at about the same time.

`AvoidTable` holds a batch's routes as padded tensors (robots padded with a route that never penalises);
`conflicts` is the exact numpy check used to choose among candidate paths. Separation stays soft: the exact
validation of a returned path is against the obstacles only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

FloatArray = npt.NDArray[np.float64]
_NEVER_M = -1e4  # the radius of a padding robot: σ((r − d)/T) underflows to exactly 0


@dataclass(frozen=True, eq=False)
class TimedPath:
    """Another robot's planned route, in map-frame metres.

    waypoints: (P, 2); that robot moves along them at `speed_mps`, starting `start_s` seconds from now
    (before, it waits at the first waypoint; after the last, it stays there). `radius_m` is the distance
    to keep from it: the sum of both robots' radii plus a margin.
    """

    waypoints: FloatArray
    speed_mps: float = 0.5
    start_s: float = 0.0
    radius_m: float = 1.0

    def __post_init__(self) -> None:
        w = np.asarray(self.waypoints, dtype=float).reshape(-1, 2)
        if len(w) == 0 or not np.all(np.isfinite(w)):
            raise ValueError("a TimedPath needs at least one finite waypoint")
        if not self.speed_mps > 0 or not self.radius_m >= 0 or not np.isfinite(self.start_s):
            raise ValueError("a TimedPath needs speed_mps > 0, radius_m >= 0 and a finite start_s")
        object.__setattr__(self, "waypoints", w)
        seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
        knots = np.asarray(self.start_s + np.concatenate([[0.0], np.cumsum(seg)]) / self.speed_mps, float)
        knots.setflags(write=False)
        object.__setattr__(self, "_knots", knots)

    def knot_times_s(self) -> FloatArray:
        """(P,) the time at which the robot reaches each waypoint (computed once: read-only)."""
        knots: FloatArray = self._knots  # type: ignore[attr-defined]
        return knots

    def position_at(self, times_s: npt.ArrayLike) -> FloatArray:
        """(..., 2) where the robot is at each time of `times_s` (...,)."""
        t = np.asarray(times_s, dtype=float)
        knots = self.knot_times_s()
        w = self.waypoints
        return np.stack([np.interp(t, knots, w[:, 0]), np.interp(t, knots, w[:, 1])], axis=-1)


def arrival_times_s(xs: torch.Tensor, speed_mps: torch.Tensor | float) -> torch.Tensor:
    """(..., M) the time at which a robot at `speed_mps` (broadcast against (...)) reaches each point of
    the paths `xs` (..., M, 2), starting now at the first."""
    seg = torch.linalg.norm(xs[..., 1:, :] - xs[..., :-1, :], dim=-1)
    arc = torch.cat([torch.zeros_like(seg[..., :1]), seg.cumsum(-1)], -1)
    speed = torch.as_tensor(speed_mps, dtype=xs.dtype)
    return arc / (speed[..., None] if speed.dim() else speed)


class AvoidTable:
    """The routes to keep away from, per problem of a batch, as padded tensors.

    knots_s: (B, R, P) times, positions: (B, R, P, 2), radius_m: (B, R); R the most routes any problem
    has, P the most waypoints any route has (a short route repeats its last waypoint, a padding robot has
    radius −1e4 and never penalises).
    """

    def __init__(self, avoid: Sequence[Sequence[TimedPath]], *, dtype: torch.dtype = torch.float32) -> None:
        b = len(avoid)
        r = max(1, max((len(a) for a in avoid), default=1))
        p = max(2, max((len(tp.waypoints) for a in avoid for tp in a), default=2))
        knots = np.zeros((b, r, p))
        knots[:] = np.arange(p)  # a padding robot: strictly increasing times, any positions
        pos = np.zeros((b, r, p, 2))
        radius = np.full((b, r), _NEVER_M)
        for i, routes in enumerate(avoid):
            for j, tp in enumerate(routes):
                t, w = tp.knot_times_s(), tp.waypoints
                k = len(w)
                # a one-point route (a robot standing still) and the padding of a short one hold the
                # last waypoint, one second apart so the interpolation never divides by zero
                knots[i, j, :k] = t
                knots[i, j, k:] = t[-1] + 1.0 + np.arange(p - k)
                pos[i, j, :k] = w
                pos[i, j, k:] = w[-1]
                radius[i, j] = tp.radius_m
        self.batch, self.robots, self.knots_per_route = b, r, p
        self.knots_s = torch.as_tensor(knots, dtype=dtype)
        self.positions = torch.as_tensor(pos, dtype=dtype)
        self.radius_m = torch.as_tensor(radius, dtype=dtype)

    def positions_at(self, times_s: torch.Tensor) -> torch.Tensor:
        """(B, R, S, 2) where each route's robot is at each time of `times_s` (B, S), holding at its ends."""
        b, s = times_s.shape
        t = times_s[:, None, :].expand(b, self.robots, s).contiguous()  # (B, R, S)
        knots = self.knots_s
        p = self.knots_per_route
        hi = torch.searchsorted(knots, t).clamp_(1, p - 1)  # knots[hi − 1] < t <= knots[hi], clamped
        lo = hi - 1
        t0, t1 = knots.gather(-1, lo), knots.gather(-1, hi)
        # before the start and after the end: hold; a zero-length step of a route divides by the clamp
        w = ((t - t0) / (t1 - t0).clamp(min=1e-9)).clamp_(0.0, 1.0)[..., None]
        p0 = self.positions.gather(2, lo[..., None].expand(b, self.robots, s, 2))
        p1 = self.positions.gather(2, hi[..., None].expand(b, self.robots, s, 2))
        return p0 + w * (p1 - p0)

    def penalty(
        self, points: torch.Tensor, times_s: torch.Tensor, temperature_m: float
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The separation penalty of sample points reached at given times.

        points: (B, S, 2) metres, times_s: (B, S). Returns the penalty Σ_r σ((r_r − d_r)/T) per point
        (B, S), its gradient with respect to the points (B, S, 2), the times held constant, and the hard
        test (B, S) bool: the point is closer than r_r to some robot r at its time.
        """
        other = self.positions_at(times_s)  # (B, R, S, 2)
        diff = points[:, None] - other
        d = torch.linalg.norm(diff, dim=-1)  # (B, R, S)
        radius = self.radius_m[..., None]
        bump = torch.sigmoid((radius - d) / temperature_m)
        # d bump / d p = −σ(1 − σ)/T · (p − o)/d; at d = 0 the direction is undefined and taken as 0
        coef = -(bump * (1 - bump)) / (temperature_m * d.clamp(min=1e-9))
        grad = (coef[..., None] * diff).sum(1)
        return bump.sum(1), grad, (d < radius).any(1)


def conflicts(
    path: npt.ArrayLike, avoid: Sequence[TimedPath], *, speed_mps: float, step_s: float = 0.1
) -> int:
    """How many time steps of `step_s`, while this robot drives `path` (P, 2) at `speed_mps` from now and
    until the last of the routes in `avoid` ends, find it closer to another robot than that route's
    radius_m."""
    close = _close_steps(path, avoid, speed_mps=speed_mps, step_s=step_s)
    return int(np.count_nonzero(close.any(axis=0))) if close.size else 0


def conflicting_routes(
    path: npt.ArrayLike, avoid: Sequence[TimedPath], *, speed_mps: float, step_s: float = 0.1
) -> list[int]:
    """The indices of the routes in `avoid` that this robot, driving `path` at `speed_mps`, comes closer
    to than their radius_m at some time step (`conflicts`'s steps)."""
    close = _close_steps(path, avoid, speed_mps=speed_mps, step_s=step_s)
    return np.flatnonzero(close.any(axis=1)).tolist() if close.size else []


def _close_steps(
    path: npt.ArrayLike, avoid: Sequence[TimedPath], *, speed_mps: float, step_s: float
) -> npt.NDArray[np.bool_]:
    """(R, T) whether this robot is closer to route r than its radius at time step t."""
    w = np.asarray(path, dtype=float).reshape(-1, 2)
    if not avoid or len(w) == 0:
        return np.zeros((0, 0), dtype=bool)
    own = TimedPath(w, speed_mps=speed_mps, radius_m=0.0)
    end = max([float(own.knot_times_s()[-1])] + [float(tp.knot_times_s()[-1]) for tp in avoid])
    t = np.arange(0.0, end + step_s, step_s)
    me = own.position_at(t)
    close = np.empty((len(avoid), len(t)), dtype=bool)
    for k, tp in enumerate(avoid):
        d = tp.position_at(t) - me
        close[k] = d[:, 0] ** 2 + d[:, 1] ** 2 < tp.radius_m**2
    return close
