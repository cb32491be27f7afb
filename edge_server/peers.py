"""The other edges, as this one sees them: their liveliness tokens (`FleetState.edges_alive`), the
routes they send and their full map updates. A standby follows those routes as its robots' plans and
adopts those maps; an active edge that receives a route with a term above its own while another edge's
token is alive steps down (edge_server.roles says why the higher term wins). A peer on a plain router
may forge what it sends: its routes and maps are taken under the same bounds as what robots send."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Protocol

from edge_server.admission import Guard, Rejects, WireBounds
from edge_server.fleet_state import FleetState
from edge_server.plan_book import PlanBook
from shared.bounds import MAX_TERM_AHEAD_S
from shared.codec import DecodeError, decode_for_key
from shared.keys import Keys, RobotTopic, parse_key
from shared.messages import MapUpdate, Route
from shared.transport import Handle, Inbox, PresenceEvent, Received, Transport

log = logging.getLogger(__name__)

MAX_MAP_VERSION_LEAD = 1_000_000
"""A peer's map version further ahead of ours is a forgery (versions grow by one per map change)."""


class FollowsMap(Protocol):
    """The fused map a standby keeps in step with the active edge's (edge_server.fusion.FusedMap)."""

    @property
    def version(self) -> int: ...

    def follow(self, update: MapUpdate) -> bool: ...


class Peers:
    """Takes in the other edges' tokens, routes and maps for `state` (the module docstring).
    `step_down(their_term, now)`: called when this edge, active, must give way to a higher term."""

    def __init__(
        self,
        state: FleetState,
        *,
        edge_id: str,
        fusion: FollowsMap,
        plans: PlanBook,
        rejects: Rejects,
        guard: Guard,
        bounds: WireBounds,
        step_down: Callable[[int, int], None],
    ) -> None:
        self._state = state
        self._edge_id = edge_id
        self._fusion = fusion
        self._plans = plans
        self._rejects = rejects
        self._guard = guard
        self._bounds = bounds
        self._step_down = step_down
        self._followed: dict[str, tuple[int, int]] = {}  # robot -> (term, seq) of the last route followed
        self._presence: Inbox[PresenceEvent] = Inbox(maxlen=1_000)
        self._inbox: Inbox[Received] = Inbox(maxlen=10_000)

    def subscribe(self, transport: Transport, keys: Keys) -> list[Handle]:
        """Watch the other edges' tokens and take in the route and map keys; the handles to close."""
        return [
            transport.watch_presence(keys.alive_edges(), self._presence),
            transport.subscribe(keys.all_robots(RobotTopic.ROUTE), self._inbox),
            transport.subscribe(keys.map(), self._inbox),
        ]

    def ingest(self, now: int) -> None:
        """Other edges: their tokens, the routes on the route keys and the full map updates."""
        alive = self._state.edges_alive
        for ev in self._presence.drain():
            try:
                edge_id = parse_key(ev.key).edge_id
            except ValueError:
                self._rejects.on_reject("alive", "bad_key")
                continue
            if edge_id is None or edge_id == self._edge_id:
                continue
            if ev.alive and edge_id not in alive:
                alive.add(edge_id)
                log.info("edge %s appeared", edge_id)
            elif not ev.alive and edge_id in alive:
                alive.discard(edge_id)
                log.warning("edge %s disappeared", edge_id)
        for sample in self._inbox.drain():
            self._guard(sample.key.rsplit("/", 1)[-1], self._take, sample, now)

    def _take(self, sample: Received, now: int) -> None:
        """One route or map another edge sent: a term beyond the edge's clock, a map version far beyond
        ours, a route without waypoints are refused and counted."""
        kind = sample.key.rsplit("/", 1)[-1]
        try:
            msg = decode_for_key(sample.key, sample.payload, bounds=self._bounds(sample.key, now))
        except DecodeError as err:
            self._rejects.on_reject(kind, err.reason, detail=str(err))
            return
        match msg:
            case Route() if msg.term > now // 1_000_000 + int(MAX_TERM_AHEAD_S * 1e3) or not msg.waypoints:
                self._rejects.on_reject(kind, "implausible_term" if msg.waypoints else "no_waypoints")
            case Route():
                self._on_route(msg, now)
            case MapUpdate() if msg.map_version > self._fusion.version + MAX_MAP_VERSION_LEAD:
                self._rejects.on_reject("map", "implausible_version", detail=f"version {msg.map_version}")
            case MapUpdate() if not self._state.active and msg.full:
                try:
                    self._fusion.follow(msg)
                except ValueError as err:
                    self._rejects.on_reject("map", "geometry", detail=str(err))
            case _:
                pass

    def _on_route(self, route: Route, now: int) -> None:
        state = self._state
        if state.active and route.term == state.term:
            return  # our own route, back from the bus
        state.peer_term = max(state.peer_term, route.term)
        if state.active:
            if route.term > state.term and state.edges_alive:
                self._step_down(route.term, now)
            else:
                return
        order = (route.term, route.seq)
        if order <= self._followed.get(route.robot_id, (-1, -1)):
            return
        plan = self._plans.plan_if_known(route.robot_id, any_record=True)
        if plan is None:  # a robot this edge never heard of: no plan, no record grows for it
            self._rejects.on_reject("route", "unknown_robot", detail=f"robot {route.robot_id!r}")
            return
        self._followed[route.robot_id] = order
        plan.follow(route, now)


__all__ = ["MAX_MAP_VERSION_LEAD", "FollowsMap", "Peers"]
