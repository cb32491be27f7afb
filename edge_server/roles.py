"""The edge's roles, active and standby: the active edge's token and queryables, a standby keeping its
map current and taking over when no other edge is alive, and stepping down on a newer term.

An active edge serves: it plans, publishes routes, the map and the fleet view, answers the metrics and
clock queries and holds the token alive/edge/<id>. A standby holds no token, serves and publishes
nothing, and follows: it fuses the robots' sightings and takes in their poses and status like the active
edge, adopts the active edge's full map updates and keeps the routes it sends as its own plans (with
their term and seq: edge_server.peers). When no other edge's token is alive (and `standby_grace_s` has
passed since it started) it takes over in that loop pass: a term above every term it has seen, and every
robot's route re-sent from the robot's pose.
Split brain (two active edges: a partition healed, a frozen edge resumed, an old primary restarted
beside the standby that replaced it): the higher term wins. Robots accept only newer (term, seq), and an
active edge that receives a route with a term above its own while another edge's token is alive steps
down to standby. Edge ids must differ; two standbys taking over in the same millisecond would share a
term (not handled: run one standby).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Protocol

from edge_server.fleet_state import FleetState
from edge_server.plan_book import PlanBook
from edge_server.planner_runner import PlannerRunner
from edge_server.sender import RouteSender
from shared.keys import Keys
from shared.transport import Handle, QueryHandler

log = logging.getLogger(__name__)


class RoleTransport(Protocol):
    """What the active role declares (shared.transport.Transport)."""

    def serve(self, key: str, handler: QueryHandler) -> Handle: ...

    def declare_token(self, key: str) -> Handle: ...


class KeepsMapCurrent(Protocol):
    """A standby's fused map, updated without replanning (edge_server.fusion.FusedMap)."""

    def update(self, now_ns: int) -> object: ...


class Roles:
    """Switches `state` between the roles: it updates `state.active` and `state.term` and holds the
    active role's handles. `serve_metrics` and `serve_clock` answer the active role's queryables;
    `due(now)` says whether a standby's map is due for an update."""

    def __init__(
        self,
        state: FleetState,
        *,
        edge_id: str,
        transport: RoleTransport,
        keys: Keys,
        serve_metrics: QueryHandler,
        serve_clock: QueryHandler,
        fusion: KeepsMapCurrent,
        fusion_due: Callable[[int], bool],
        runner: PlannerRunner,
        plans: PlanBook,
        sender: RouteSender,
        grace_s: float,
    ) -> None:
        self._state = state
        self._edge_id = edge_id
        self._transport = transport
        self._keys = keys
        self._serve_metrics = serve_metrics
        self._serve_clock = serve_clock
        self._fusion = fusion
        self._fusion_due = fusion_due
        self._runner = runner
        self._plans = plans
        self._sender = sender
        self._grace_ns = grace_s * 1e9
        self._standby_since_ns = 0
        self.role_handles: list[Handle] = []
        """The active role's queryables and token; empty while standing by."""

    def activate(self, now: int) -> None:
        """Take up the role `state.active` says (declaring the token and queryables when active)."""
        self._standby_since_ns = now
        if self._state.active:
            self._declare_active()

    def _declare_active(self) -> None:
        t = self._transport
        self.role_handles = [
            t.serve(self._keys.metrics(), self._serve_metrics),
            t.serve(self._keys.clock(), self._serve_clock),
            t.declare_token(self._keys.alive_edge(self._edge_id)),
        ]

    def close(self) -> None:
        """Give up the active role's queryables and token (a standby holds none)."""
        for h in reversed(self.role_handles):
            h.close()
        self.role_handles = []

    def step_down(self, their_term: int, now: int) -> None:
        """Become a standby: another edge is alive and sends routes with a term above ours."""
        state = self._state
        log.warning(
            "edge %s: routes with term %d > own term %d while edge(s) %s are alive: stepping down to standby",
            self._edge_id,
            their_term,
            state.term,
            ", ".join(sorted(state.edges_alive)),
        )
        state.active = False
        self.close()
        self._runner.abandon()  # its result, if it comes, is ignored
        self._standby_since_ns = now

    def standby_step(self, now: int) -> bool:
        """A standby's loop pass after ingesting: keep the fused map current; take over when no other
        edge is alive. Returns whether it took over (then the pass goes on as an active edge's)."""
        if self._fusion_due(now):
            self._fusion.update(now)
        if self._state.edges_alive or now - self._standby_since_ns < self._grace_ns:
            return False
        self.take_over(now)
        return True

    def take_over(self, now: int) -> None:
        """Become the active edge: a new term above every term seen, the role's handles, and every
        robot's followed route re-sent at once from where the robot is."""
        state = self._state
        state.term = max(now // 1_000_000, state.peer_term + 1, state.term + 1)
        state.active = True
        self._declare_active()
        log.warning("edge %s takes over the fleet (term %d)", self._edge_id, state.term)
        self._plans.adopt_goals()
        sent = self._sender.resend(now, by_id=True)
        log.info("edge %s re-sent %d route(s) with term %d", self._edge_id, sent, state.term)


__all__ = ["Roles"]
