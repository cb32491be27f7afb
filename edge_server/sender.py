"""The loop's last stage: the routes go out. A decided route (`RouteDecision`) is adopted by its robot's
plan and published; every current route is re-sent from where its robot is (`resend`): at `refresh_s`
in every active pass, which releases the next part of it (the lease), and all at once when a standby
takes over. Each route carries the edge's term and the map version, and is stamped when it is sent."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from edge_server.fleet_state import FleetState
from edge_server.routes import RobotPlan, RouteCause, RouteConfig, RouteDecision
from shared.codec import encode
from shared.keys import Keys

log = logging.getLogger(__name__)


class Puts(Protocol):
    """The transport's put (shared.transport.Transport)."""

    def put(self, key: str, payload: bytes) -> None: ...


class CountsSent(Protocol):
    """Where sent routes are counted (edge_server.metrics.EdgeMetrics)."""

    def on_sent(self, robot_id: str, key_kind: str, payload_bytes: int, sent_ns: int) -> None: ...

    def on_cause_to_publish(self, robot_id: str, latency_ns: int) -> None: ...

    def on_goal_to_publish(self, robot_id: str, latency_ns: int) -> None: ...


class RouteSender:
    """Publishes the routes of the plans in `state` on `transport` (the module docstring).
    `map_version`: the fused map's version now, which every route carries."""

    def __init__(
        self,
        state: FleetState,
        *,
        transport: Puts,
        keys: Keys,
        metrics: CountsSent,
        routes: RouteConfig,
        map_version: Callable[[], int],
        clock_ns: Callable[[], int],
    ) -> None:
        self._state = state
        self._transport = transport
        self._keys = keys
        self._metrics = metrics
        self._routes = routes
        self._map_version = map_version
        self._clock_ns = clock_ns

    def apply(self, decisions: Sequence[RouteDecision], now: int) -> None:
        """Make each decided route its robot's current one and send it."""
        for d in decisions:
            plan = self._state.plans[d.robot_id]
            plan.adopt(d, now)
            self.send(plan, d.waypoints, now, d.cause_ns, cause=d.cause)

    def send(
        self, plan: RobotPlan, waypoints: np.ndarray, now: int, cause_ns: int, *, cause: RouteCause = ""
    ) -> None:
        """Publish `waypoints` as `plan`'s next route (the edge's term, the map version, the lease),
        stamped when it is sent (later than `now`, the loop pass's start, by the work done since).
        `cause` ("sighting", "goal"): its cause-to-publish latency is counted under that cause."""
        now = max(now, self._clock_ns())
        msg = plan.route_message(
            waypoints,
            now_ns=now,
            term=self._state.term,
            map_version=self._map_version(),
            cfg=self._routes,
            cause_ns=cause_ns,
            cause=cause,
        )
        payload = encode(msg)
        self._transport.put(self._keys.route(plan.robot_id), payload)
        self._metrics.on_sent(plan.robot_id, "route", len(payload), now)
        if cause == "sighting" and cause_ns:
            self._metrics.on_cause_to_publish(plan.robot_id, now - cause_ns)
        elif cause == "goal" and cause_ns:
            self._metrics.on_goal_to_publish(plan.robot_id, now - cause_ns)

    def resend(self, now: int, *, older_than_s: float | None = None, by_id: bool = False) -> int:
        """Re-send the current route of every alive robot with a known pose, from where it is: those last
        sent at least `older_than_s` ago (None: all), in plan order or with `by_id` by robot id; returns
        how many were sent."""
        plans = self._state.plans
        sent = 0
        for rid, plan in sorted(plans.items()) if by_id else plans.items():
            rec = self._state.registry.peek(rid)
            if rec is None or rec.pose is None or not rec.alive or not plan.route_current():
                continue
            if older_than_s is not None and now - plan.sent_ns < older_than_s * 1e9:
                continue
            self.send(plan, plan.rest_of_route(rec.pose.x_m, rec.pose.y_m), now, 0)
            sent += 1
        return sent


__all__ = ["CountsSent", "Puts", "RouteSender"]
