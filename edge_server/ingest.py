"""The loop's first stage: drain what the transport put in the inboxes, decode every payload strictly
(a bad one is counted by reason and dropped) and dispatch it: presence to the registry, poses and
statuses to the registry and the robots' plans, clients' goals to the plans, sightings to the intake
(edge_server.intake), which fuses them. Sightings come last in a pass: the robots' latest positions
are known by then."""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from typing import Protocol

from edge_server.admission import Guard, MapArea, Rejects, WireBounds, position
from edge_server.fleet_state import FleetState, Radii
from edge_server.intake import RobotDisc, SightingIntake
from edge_server.plan_book import PlanBook
from edge_server.routes import RobotPlan, RouteConfig
from edge_server.trust import EvidenceGate, Held
from shared.codec import DecodeError, decode_for_key
from shared.keys import Keys, RobotTopic, parse_key
from shared.messages import Goal, Pose, Sightings, Status
from shared.transport import Handle, Inbox, PresenceEvent, Received, Transport

log = logging.getLogger(__name__)

_SUBSCRIBED = (RobotTopic.POSE, RobotTopic.STATUS, RobotTopic.GOAL)
# Sightings are subscribed reliably: robots keep their recent sightings, and this edge gets them as
# history when it (re)starts and again after a link cut (shared.transport, reliable keys); the
# SightingLedger drops the copies.
_SUBSCRIBED_RELIABLE = (RobotTopic.SIGHTINGS,)


class _WakingInbox(Inbox[Received]):
    """An `Inbox` that sets `wake` on every push."""

    def __init__(self, wake: threading.Event, maxlen: int) -> None:
        super().__init__(maxlen=maxlen)
        self._wake = wake

    def push(self, item: Received) -> None:
        super().push(item)
        self._wake.set()


class Inboxes:
    """What the transport fills for the loop: the robots' messages, their sightings (which wake the loop
    at once: the path from a sighting to a rerouted robot does not wait out the loop's period) and their
    presence."""

    def __init__(self) -> None:
        self.wake = threading.Event()
        self.messages: Inbox[Received] = Inbox(maxlen=50_000)
        self.sightings: Inbox[Received] = _WakingInbox(self.wake, maxlen=50_000)
        self.presence: Inbox[PresenceEvent] = Inbox(maxlen=10_000)

    def subscribe(self, transport: Transport, keys: Keys) -> list[Handle]:
        """Subscribe the inboxes to every robot's keys; the handles to close."""
        handles = [transport.subscribe(keys.all_robots(t), self.messages) for t in _SUBSCRIBED]
        handles += [
            transport.subscribe_reliable(keys.all_robots(t), self.sightings) for t in _SUBSCRIBED_RELIABLE
        ]
        handles.append(transport.watch_presence(keys.alive_robots(), self.presence))
        return handles


class IngestMetrics(Rejects, Protocol):
    """What the ingest stage counts (edge_server.metrics.EdgeMetrics)."""

    def on_message(self, robot_id: str, key_kind: str, payload_bytes: int, received_ns: int) -> None: ...

    def on_pose_age(self, robot_id: str, age_ns: int) -> None: ...

    def on_sighting_to_route(
        self, robot_id: str, latency_ns: int, *, route_seq: int | None = None
    ) -> None: ...

    def on_goal_to_route(self, robot_id: str, latency_ns: int) -> None: ...


class Ingest:
    """Drains `inboxes` once per loop pass and dispatches what it decodes (the module docstring)."""

    def __init__(
        self,
        state: FleetState,
        inboxes: Inboxes,
        *,
        plans: PlanBook,
        evidence: EvidenceGate,
        intake: SightingIntake,
        metrics: IngestMetrics,
        guard: Guard,
        bounds: WireBounds,
        on_map: MapArea,
        radii: Radii,
        routes: RouteConfig,
    ) -> None:
        self._state = state
        self._inboxes = inboxes
        self._plans = plans
        self._evidence = evidence
        self._intake = intake
        self._metrics = metrics
        self._guard = guard
        self._bounds = bounds
        self._on_map = on_map
        self._radii = radii
        self._routes = routes

    def drain(self, now: int) -> None:
        """Take in everything received since the last pass: presence, then messages, then sightings."""
        self._presence()
        if len(self._state.plans) > self._state.registry.max_records:
            keep = self._plans.forget_evicted()
            for rid in [r for r in self._evidence.robots() if r not in keep]:
                self._evidence.forget(rid, rate=True)
        for sample in self._inboxes.messages.drain():
            self._handle(sample, now)
        held = self._evidence.release()  # sightings that waited for their robot's token or first pose
        sightings = self._inboxes.sightings.drain()  # after the poses: the robots' latest positions are known
        if sightings or held:
            robots = [(r, x, y, self._radii(r)) for r, x, y in self._state.registry.alive_positions()]
            for h in held:
                self._guard("sightings", self._intake.take, h, now, robots)
            for sample in sightings:
                self._handle(sample, now, robots=robots)

    def _presence(self) -> None:
        for ev in self._inboxes.presence.drain():
            try:
                parsed = parse_key(ev.key)
            except ValueError:
                self._metrics.on_reject("alive", "bad_key")
                continue
            if parsed.robot_id is None:
                continue
            self._state.registry.on_presence(parsed.robot_id, ev.alive, ev.received_ns)
            self._evidence.forget(parsed.robot_id)
            log.info("robot %s %s", parsed.robot_id, "appeared" if ev.alive else "disappeared")
            if ev.alive:
                self._plans.plan_for(parsed.robot_id)

    def _handle(self, sample: Received, now: int, *, robots: Sequence[RobotDisc] = ()) -> None:
        """Take one received sample (under the guard); `robots`: the alive robots as of this pass's
        poses, which a sighting's hits near them are not evidence of."""
        topic = sample.key.rsplit("/", 1)[-1]
        self._guard(topic, self._take, sample, topic, now, robots)

    def _take(self, sample: Received, topic: str, now: int, robots: Sequence[RobotDisc]) -> None:
        try:
            msg = decode_for_key(sample.key, sample.payload, bounds=self._bounds(sample.key, now))
        except DecodeError as err:
            self._metrics.on_reject(topic, err.reason, detail=str(err))
            return
        rid = str(getattr(msg, "robot_id", ""))
        self._metrics.on_message(rid, topic, len(sample.payload), sample.received_ns)
        match msg:
            case Pose() | Sightings() if not self._on_map(*position(msg)):
                # a robot is on its map: this is garbage (and huge coordinates would overflow grid casts)
                self._metrics.on_reject(topic, "off_map", detail=f"at ({position(msg)[0]:.6g}, ...)")
            case Pose():
                self._on_pose(msg, sample, topic, now)
            case Sightings():
                self._intake.take(Held(msg, sample.received_ns, now), now, robots)
            case Status():
                self._on_status(msg, sample, topic, now)
            case Goal():
                self._on_goal(msg, topic)
            case _:
                self._metrics.on_reject(topic, "wrong_type")

    def _on_pose(self, msg: Pose, sample: Received, topic: str, now: int) -> None:
        rid = msg.robot_id
        verdict = self._state.registry.on_pose(msg, sample.received_ns, now_ns=now)
        if not verdict:
            self._metrics.on_reject(topic, str(verdict.refusal), detail=f"robot {rid!r} seq {msg.seq}")
            return
        self._evidence.on_pose(msg)
        # the pose's stamp on the edge's clock: the robot's estimate of the offset corrects it
        self._metrics.on_pose_age(rid, sample.received_ns - (msg.stamp_ns + self._state.offset_ns(rid)))
        if (plan := self._plans.plan_if_known(rid)) is not None:
            plan.check_off_route(msg, self._routes)
            plan.check_progress(msg, now, self._routes)

    def _on_status(self, msg: Status, sample: Received, topic: str, now: int) -> None:
        rid = msg.robot_id
        verdict = self._state.registry.on_status(msg, sample.received_ns, now_ns=now)
        if not verdict:
            self._metrics.on_reject(topic, str(verdict.refusal), detail=f"robot {rid!r} seq {msg.seq}")
            return
        if msg.clock_rtt_ns >= 0:
            self._state.clock_offsets[rid] = (msg.clock_offset_ns, msg.clock_rtt_ns)
        if (plan := self._plans.plan_if_known(rid)) is not None:
            self._reached(plan, msg, now)

    def _reached(self, plan: RobotPlan, status: Status, now: int) -> None:
        if status.route_latency_ns >= 0:
            # the route the latency is of (a quick route superseded before a status went out is still
            # counted); a robot that does not say is taken to report its current route's
            of_seq = status.route_latency_seq if status.route_latency_seq >= 0 else status.route_seq
            match plan.route_receipt(of_seq):  # the route's measured cause, once per route
                case "sighting":
                    self._metrics.on_sighting_to_route(plan.robot_id, status.route_latency_ns)
                case "goal":
                    self._metrics.on_goal_to_route(plan.robot_id, status.route_latency_ns)
                case _:
                    pass
        if plan.on_status(status, now):
            log.info(
                "robot %s reached goal %s (%d so far)", plan.robot_id, status.goal_id, plan.goals_reached
            )

    def _on_goal(self, msg: Goal, topic: str) -> None:
        rid = msg.robot_id
        if not self._on_map(msg.x_m, msg.y_m):
            self._metrics.on_reject(topic, "off_map", detail=f"goal ({msg.x_m:.6g}, {msg.y_m:.6g})")
            return
        plan = self._plans.plan_if_known(rid, any_record=True)
        if plan is None:
            self._metrics.on_reject(topic, "unknown_robot", detail=f"robot {rid!r}")
            return
        log.info("goal %s for %s from a client: (%.2f, %.2f)", msg.goal_id, rid, msg.x_m, msg.y_m)
        plan.set_goal(msg)


__all__ = ["Inboxes", "Ingest"]
