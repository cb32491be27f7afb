"""The edge's roles, active and standby: the active edge's token and queryables, a standby following the
active edge's routes and map, taking over when no other edge is alive, and stepping down on a newer term.

An active edge serves: it plans, publishes routes, the map and the fleet view, answers the metrics and
clock queries and holds the token alive/edge/<id>. A standby holds no token, serves and publishes
nothing, and follows: it fuses the robots' sightings and takes in their poses and status like the active
edge, adopts the active edge's full map updates (FusedMap.follow) and keeps the routes it sends as its
own plans (with their term and seq). When no other edge's token is alive (and `standby_grace_s` has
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
from typing import TYPE_CHECKING

import numpy as np

from edge_server.persist import adopt_goal
from shared.bounds import MAX_TERM_AHEAD_S
from shared.codec import DecodeError, decode_for_key
from shared.keys import RobotTopic, parse_key
from shared.messages import Goal, MapUpdate, Route
from shared.transport import Handle, Inbox, PresenceEvent, Received

if TYPE_CHECKING:
    from edge_server.server import EdgeServer

log = logging.getLogger(__name__)

MAX_MAP_VERSION_LEAD = 1_000_000
"""A peer's map version further ahead of ours is a forgery (versions grow by one per map change)."""


class Roles:
    """Switches `edge` between the roles: it updates `edge.active`, `edge.term` and `edge.edges_alive`
    (other edges' ids whose alive/edge token is up) and holds the active role's handles. It starts in
    the role `edge.active` says (declaring the token and queryables when active)."""

    def __init__(self, edge: EdgeServer) -> None:
        self.edge = edge
        self._highest_term = 0  # the highest term seen in another edge's routes
        self._followed: dict[str, tuple[int, int]] = {}  # robot -> (term, seq) of the last route followed
        self._standby_since_ns = edge.clock_ns()
        self.role_handles: list[Handle] = []
        self._edge_presence: Inbox[PresenceEvent] = Inbox(maxlen=1_000)
        self._peer_inbox: Inbox[Received] = Inbox(maxlen=10_000)
        self.handles: list[Handle] = []  # closed with the edge's other subscriptions
        t, keys = edge.transport, edge.keys
        self.handles.append(t.watch_presence(keys.alive_edges(), self._edge_presence))
        self.handles.append(t.subscribe(keys.all_robots(RobotTopic.ROUTE), self._peer_inbox))
        self.handles.append(t.subscribe(keys.map(), self._peer_inbox))
        if edge.active:
            self._declare_active()

    def _declare_active(self) -> None:
        edge = self.edge
        t = edge.transport
        self.role_handles = [
            t.serve(edge.keys.metrics(), edge.outputs.serve_metrics),
            t.serve(edge.keys.clock(), edge.outputs.serve_clock),
            t.declare_token(edge.keys.alive_edge(edge.cfg.edge_id)),
        ]

    def close(self) -> None:
        """Give up the active role's queryables and token (a standby holds none)."""
        for h in reversed(self.role_handles):
            h.close()
        self.role_handles = []

    def ingest_peers(self, now: int) -> None:
        """Other edges: their tokens, the routes on the route keys and the full map updates."""
        edge = self.edge
        for ev in self._edge_presence.drain():
            try:
                edge_id = parse_key(ev.key).edge_id
            except ValueError:
                edge.metrics.on_reject("alive", "bad_key")
                continue
            if edge_id is None or edge_id == edge.cfg.edge_id:
                continue
            if ev.alive and edge_id not in edge.edges_alive:
                edge.edges_alive.add(edge_id)
                log.info("edge %s appeared", edge_id)
            elif not ev.alive and edge_id in edge.edges_alive:
                edge.edges_alive.discard(edge_id)
                log.warning("edge %s disappeared", edge_id)
        for sample in self._peer_inbox.drain():
            edge.guarded(sample.key.rsplit("/", 1)[-1], self._take_peer, sample, now)

    def _take_peer(self, sample: Received, now: int) -> None:
        """One route or map another edge sent, under the same bounds as what robots send (a peer on a
        plain router may forge them): a term beyond the edge's clock, a map version far beyond ours, a
        route without waypoints are refused and counted."""
        edge = self.edge
        kind = sample.key.rsplit("/", 1)[-1]
        try:
            msg = decode_for_key(sample.key, sample.payload, bounds=edge.bounds_for(sample.key, now))
        except DecodeError as err:
            edge.metrics.on_reject(kind, err.reason, detail=str(err))
            return
        match msg:
            case Route() if msg.term > now // 1_000_000 + int(MAX_TERM_AHEAD_S * 1e3) or not msg.waypoints:
                edge.metrics.on_reject(kind, "implausible_term" if msg.waypoints else "no_waypoints")
            case Route():
                self._on_peer_route(msg, now)
            case MapUpdate() if msg.map_version > edge.fusion.version + MAX_MAP_VERSION_LEAD:
                edge.metrics.on_reject("map", "implausible_version", detail=f"version {msg.map_version}")
            case MapUpdate() if not edge.active and msg.full:
                try:
                    edge.fusion.follow(msg)
                except ValueError as err:
                    edge.metrics.on_reject("map", "geometry", detail=str(err))
            case _:
                pass

    def _on_peer_route(self, route: Route, now: int) -> None:
        edge = self.edge
        if edge.active and route.term == edge.term:
            return  # our own route, back from the bus
        self._highest_term = max(self._highest_term, route.term)
        if edge.active:
            if route.term > edge.term and edge.edges_alive:
                self._step_down(route.term, now)
            else:
                return
        order = (route.term, route.seq)
        if order <= self._followed.get(route.robot_id, (-1, -1)):
            return
        plan = edge.plan_if_known(route.robot_id, any_record=True)
        if plan is None:  # a robot this edge never heard of: no plan, no record grows for it
            edge.metrics.on_reject("route", "unknown_robot", detail=f"robot {route.robot_id!r}")
            return
        self._followed[route.robot_id] = order
        plan.waypoints = np.asarray(route.waypoints, dtype=float).reshape(-1, 2)
        plan.seq = route.seq
        plan.sent_ns = now
        plan.route_goal_id = route.goal_id
        plan.route_map_version = route.map_version
        if plan.goal is None or plan.goal.goal_id != route.goal_id:
            # the active edge's goal travels only as its route's end
            x_m, y_m = route.waypoints[-1]
            plan.goal = Goal(route.robot_id, route.goal_id, route.stamp_ns, x_m, y_m)
            plan.goal_reached_ns = 0
        plan.pending, plan.pending_cause_ns = None, 0
        plan.failures, plan.retry_after_ns = 0, 0

    def _step_down(self, their_term: int, now: int) -> None:
        edge = self.edge
        log.warning(
            "edge %s: routes with term %d > own term %d while edge(s) %s are alive: stepping down to standby",
            edge.cfg.edge_id,
            their_term,
            edge.term,
            ", ".join(sorted(edge.edges_alive)),
        )
        edge.active = False
        self.close()
        edge.replanner.inflight = None  # its result, if it comes, is ignored
        self._standby_since_ns = now

    def standby_step(self, now: int) -> bool:
        """A standby's loop pass after ingesting: keep the fused map current; take over when no other
        edge is alive. Returns whether it took over (then the pass goes on as an active edge's)."""
        edge = self.edge
        if edge.due("fusion", now, edge.cfg.fusion_period_s):
            edge.fusion.update(now)
        if edge.edges_alive or now - self._standby_since_ns < edge.cfg.standby_grace_s * 1e9:
            return False
        self.take_over(now)
        return True

    def take_over(self, now: int) -> None:
        """Become the active edge: a new term above every term seen, the role's handles, and every
        robot's followed route re-sent at once from where the robot is."""
        edge = self.edge
        edge.term = max(now // 1_000_000, self._highest_term + 1, edge.term + 1)
        edge.active = True
        self._declare_active()
        log.warning("edge %s takes over the fleet (term %d)", edge.cfg.edge_id, edge.term)
        sent = 0
        for rid, plan in sorted(edge.plans.items()):
            if plan.goal is not None:
                adopt_goal(edge.tasks, plan.goal)
            rec = edge.peek(rid)
            if plan.waypoints is None or rec is None or rec.pose is None or not rec.alive:
                continue
            if plan.goal_reached_ns or plan.route_goal_id != (plan.goal.goal_id if plan.goal else ""):
                continue
            rest = plan.rest_of_route(rec.pose.x_m, rec.pose.y_m)
            edge.replanner.send(plan, rest, now, 0)
            sent += 1
        log.info("edge %s re-sent %d route(s) with term %d", edge.cfg.edge_id, sent, edge.term)


__all__ = ["Roles"]
