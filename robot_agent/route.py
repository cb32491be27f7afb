"""The robot's side of the route lease: which routes it accepts, how long the released part is its own,
and which goals it has already counted as reached.

A route from the edge is a lease on its first `released` waypoints for `lease_s` seconds from receipt
(docs/design.md). Routes are ordered by (term, seq): the edge raises `term` when it restarts, so a restarted
edge's routes win over the old edge's late ones. A term is the edge's start on its clock in ms, so one
more than `MAX_TERM_AHEAD_S` ahead of the edge's clock now is a forgery ("implausible_term"). A route
not newer than the last accepted one is stale, unless no newer one has come for `FALLBACK_SILENCE_S`:
the edge that sent the last one is gone, or that one was forged once (a peer on a router without access
rules) and the real edge's routes, which look older, must not be shut out for good. Pure logic on the
robot's own clock; no transport here.
"""

from __future__ import annotations

import collections
import logging
from dataclasses import dataclass

from shared.bounds import MAX_TERM_AHEAD_S
from shared.messages import Route

log = logging.getLogger(__name__)

_REMEMBERED_GOALS = 256  # goal ids kept to count each goal once; older ones are forgotten
FALLBACK_SILENCE_S = 3.0
"""An older-looking route is taken once the last accepted route's sender has been silent this long (the
edge re-sends every route each second)."""


@dataclass(frozen=True)
class Lease:
    """An accepted route and when this robot received it (its own clock, ns)."""

    route: Route
    received_ns: int

    @property
    def expires_ns(self) -> int:
        """When the lease runs out: `lease_s` after receipt."""
        return self.received_ns + int(self.route.lease_s * 1e9)

    def expired(self, now_ns: int) -> bool:
        return now_ns >= self.expires_ns

    @property
    def released_points(self) -> list[tuple[float, float]]:
        """The waypoints the robot may drive: the first `released` ones, in the map frame (m)."""
        return list(self.route.waypoints[: self.route.released])

    @property
    def releases_goal(self) -> bool:
        """Whether the released part ends at the route's last waypoint (so reaching it is arriving)."""
        return 0 < self.route.released == len(self.route.waypoints)

    @property
    def order(self) -> tuple[int, int]:
        return self.route.term, self.route.seq


class RouteBook:
    """Accepts routes newer than the last accepted one, keeps the current lease and the counters.

    `routes_rejected` counts refused routes, `rejected_by` by reason: "stale" (not newer in (term, seq)
    than the last accepted), "implausible_term" (module docstring); `route_latency_ns` is the last
    accepted route's cause stamp to its receipt (-1: none), of route `route_latency_seq`.
    """

    def __init__(self) -> None:
        self.lease: Lease | None = None
        self.routes_accepted = 0
        self.routes_rejected = 0
        self.rejected_by: dict[str, int] = {}
        self.route_latency_ns = -1
        self.route_latency_seq = -1  # the route it is of
        self.goals_reached = 0
        self._reached: collections.OrderedDict[str, None] = collections.OrderedDict()

    @property
    def lease_taken_ns(self) -> int:
        """When the current lease was accepted (this robot's clock; 0 before the first)."""
        return 0 if self.lease is None else self.lease.received_ns

    def _reject(self, route: Route, reason: str, what: str, *, quiet: bool = False) -> bool:
        self.routes_rejected += 1
        n = self.rejected_by.get(reason, 0)
        self.rejected_by[reason] = n + 1
        if n == 0 and not quiet:
            log.warning("%s: rejected a route (%s): %s", route.robot_id, reason, what)
        else:
            log.debug("%s: rejected a route (%s): %s", route.robot_id, reason, what)
        return False

    @property
    def last_order(self) -> tuple[int, int] | None:
        """(term, seq) of the last accepted route, None before the first."""
        return None if self.lease is None else self.lease.order

    def offer(self, route: Route, *, now_ns: int, received_wall_ns: int, clock_offset_ns: int = 0) -> bool:
        """Accept `route` if it is newer than the last accepted one (module docstring); returns whether
        it was accepted.

        now_ns: this robot's clock at receipt (the lease runs from it). received_wall_ns: the wall clock
        at receipt, against which the edge's `cause_stamp_ns` gives the route latency. clock_offset_ns:
        the edge's clock − this robot's (shared.clock; 0 before an estimate).
        """
        edge_now_ms = (received_wall_ns + clock_offset_ns) // 1_000_000
        if route.term > edge_now_ms + int(MAX_TERM_AHEAD_S * 1e3):
            return self._reject(route, "implausible_term", f"term {route.term} is ahead of the edge's clock")
        last = self.last_order
        if last is not None and (route.term, route.seq) <= last:
            if now_ns - self.lease_taken_ns < FALLBACK_SILENCE_S * 1e9:
                return self._reject(
                    route, "stale", f"(term {route.term}, seq {route.seq}) not newer than {last}", quiet=True
                )
            log.warning(
                "%s: takes route (term %d, seq %d), older than (term %d, seq %d), whose sender is silent",
                route.robot_id,
                route.term,
                route.seq,
                *last,
            )
        self.lease = Lease(route, now_ns)
        self.routes_accepted += 1
        if route.cause_stamp_ns > 0:
            self.route_latency_ns = max(0, received_wall_ns - route.cause_stamp_ns)
            self.route_latency_seq = route.seq
        return True

    def goal_key(self) -> str | None:
        """The key a reached goal is counted under: its goal id, or the route's (term, seq) without one."""
        if self.lease is None:
            return None
        route = self.lease.route
        return route.goal_id or f"route:{route.term}:{route.seq}"

    def mark_arrived(self) -> bool:
        """Count the current route's goal as reached, once per goal; returns whether it was new."""
        key = self.goal_key()
        if key is None or key in self._reached:
            return False
        self._reached[key] = None
        if len(self._reached) > _REMEMBERED_GOALS:
            self._reached.popitem(last=False)
        self.goals_reached += 1
        return True


__all__ = ["FALLBACK_SILENCE_S", "Lease", "RouteBook"]
