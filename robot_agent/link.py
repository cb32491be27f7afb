"""A robot's fleet I/O on its `Transport`: what it declares (and undeclares together), what it accepts
from the network, and the clock estimate it puts received stamps on.

Every publisher drops under congestion: a robot's control loop never waits on the network, and pose and
status are periodic (a lost one is replaced within a period). Sightings are evidence that is not
repeated: their publisher keeps the last `sightings_history` on board, and the edge's reliable subscriber
fetches what it missed (shared.transport, reliable keys). Inboxes are drained without blocking, once
per tick; a payload that fails to decode, or lies off this robot's map, is counted by reason and
dropped (`bad_payloads`).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import replace
from typing import Protocol

from robot_agent.body import FloatArray
from robot_agent.config import AgentConfig
from robot_agent.others import FleetSnapshot, OtherRobots
from shared.bounds import Bounds
from shared.codec import DecodeError, decode_for_key, encode
from shared.keys import Keys, RobotTopic
from shared.maps.scenario import DEFAULT_ROBOT_RADIUS_M, Scenario
from shared.messages import FleetView, Message, Pose, Route, Status
from shared.participant import Declarations, RejectLog
from shared.transport import Inbox, Publisher, Received, Transport

log = logging.getLogger(__name__)

MAX_OTHER_RADIUS_M = 2.0  # an AGV's footprint; a FleetView's radius beyond it (and the scenario's) is cut


@functools.lru_cache(maxsize=4096)  # a few seconds of a big fleet's poses
def _decode_shared(key: str, payload: bytes, bounds: Bounds) -> Message:
    """`decode_for_key` of another robot's pose or of the edge's FleetView, memoised per process: every
    agent of a process receives the same payloads, and decoding is a pure function of (key, payload,
    bounds: the map's, no clock), so each is decoded once rather than once per agent. A payload that
    fails raises DecodeError and is not kept."""
    return decode_for_key(key, payload, bounds=bounds)


@functools.lru_cache(maxsize=64)  # a few seconds of fleet views
def _view_snapshot(key: str, payload: bytes, bounds: Bounds, max_radius_m: float) -> FleetSnapshot:
    """The robots of the FleetView `payload` on `key` as arrays, made once per process (decoded on its
    own, not in `_decode_shared`'s larger cache: a view can be large); radii above `max_radius_m` (the
    largest robot this robot knows of, at least `MAX_OTHER_RADIUS_M`) are cut to it, so a forged view
    cannot wall a robot in. Raises DecodeError for a bad one."""
    msg = decode_for_key(key, payload, bounds=bounds)
    assert isinstance(msg, FleetView)  # decode_for_key checked the message kind against the key
    return FleetSnapshot.of([(rid, x, y, min(r, max_radius_m)) for rid, x, y, _, r in msg.robots])


class RouteTaker(Protocol):
    """Where an accepted-looking route goes (`RouteBook.offer`, `Brain.offer_route`): True if taken."""

    def __call__(self, route: Route, *, now_ns: int, received_wall_ns: int, clock_offset_ns: int) -> bool: ...


class FleetLink:
    """Robot `robot_id`'s I/O under `keys`: its pose and status out, its routes and the other robots'
    positions in (from their poses, or from the edge's FleetView: `AgentConfig.others_from`), and the
    publishers and subscribers its core adds. `announce` declares the robot alive once all are there."""

    def __init__(
        self, robot_id: str, scenario: Scenario, transport: Transport, *, keys: Keys, config: AgentConfig
    ) -> None:
        self.robot_id = robot_id
        self.keys = keys
        self._transport = transport
        self._from_view = config.others_from == "edge"
        self._area_bounds = Bounds(
            area_m=scenario.grid.extent_m, margin_m=config.margin_m, max_lease_s=config.max_lease_s
        )
        self._radius_by_id = {r.robot_id: r.radius_m for r in scenario.robots}
        self._max_radius_m = max([MAX_OTHER_RADIUS_M, *self._radius_by_id.values()])
        self._rejects = RejectLog(log, prefix=robot_id)
        self.bad_payloads = self._rejects.counts  # by reason
        # the other robots: their latest positions, forgotten `pose_max_age_s` after the last news of them
        self.others = OtherRobots(robot_id, max_age_ns=int(config.pose_max_age_s * 1e9))
        # (edge clock − robot clock, ping round trip) in ns from the process's clock thread; -1: none yet
        self.clock: tuple[int, int] = (0, -1)
        self.route_age_ns = -1  # last accepted route: its stamp to its receipt, on the edge's clock
        self._declared = Declarations()
        self._own_pose_key = keys.pose(robot_id)
        self._pose_pub = self.publisher(self._own_pose_key)
        self._status_pub = self.publisher(keys.status(robot_id))
        self._route_inbox: Inbox[Received] = Inbox(config.route_inbox_len)
        self._others_inbox: Inbox[Received] = Inbox(config.pose_inbox_len)
        self.subscribe(keys.route(robot_id), self._route_inbox)
        self.subscribe(
            keys.fleet_view() if self._from_view else keys.all_robots(RobotTopic.POSE), self._others_inbox
        )

    # --- declarations -----------------------------------------------------------------------------------

    def publisher(self, key: str) -> Publisher:
        """A publisher on `key` that drops under congestion, undeclared by `close`."""
        return self._declared.keep_publisher(self._transport.publisher(key, droppable=True))

    def reliable_publisher(self, key: str, *, history: int) -> Publisher:
        """A publisher on `key` that keeps its last `history` samples for late subscribers."""
        return self._declared.keep_publisher(self._transport.reliable_publisher(key, history=history))

    def subscribe(self, key: str, inbox: Inbox[Received]) -> None:
        """Samples on `key` go to `inbox` until `close`."""
        self._declared.keep(self._transport.subscribe(key, inbox))

    def announce(self) -> None:
        """Declare the robot's liveliness token: the edge plans for it from then on."""
        self._declared.keep(self._transport.declare_token(self.keys.alive_robot(self.robot_id)))

    @property
    def closed(self) -> bool:
        return self._declared.closed

    def close(self) -> None:
        """Undeclare the token, the subscribers and the publishers (the transport stays open)."""
        self._declared.close()

    # --- inputs -----------------------------------------------------------------------------------------

    def bounds(self, *, now_ns: int | None = None) -> Bounds:
        """What a received payload must be: on this robot's map (plus the margin) and, with `now_ns`,
        stamped near this robot's clock after the edge's clock offset."""
        return replace(self._area_bounds, now_ns=now_ns, clock_offset_ns=-self.clock[0])

    def set_clock(self, offset_ns: int, rtt_ns: int) -> None:
        """The clock estimate (shared.clock) to report and to put route stamps on this clock; any thread."""
        self.clock = (int(offset_ns), int(rtt_ns))  # one tuple: readers never see half an update

    def decode(self, sample: Received, now_ns: int) -> Message | None:
        """The message of `sample` received by `now_ns` (this robot's map and clock), or None, counted."""
        try:
            return decode_for_key(sample.key, sample.payload, bounds=self.bounds(now_ns=now_ns))
        except DecodeError as err:
            self._rejects.add(sample.key, err)
            return None

    def take_routes(self, now_ns: int, take: RouteTaker) -> None:
        """Offer every route received since the last tick to `take`, in order of receipt."""
        for sample in self._route_inbox.drain():
            # a route this robot cannot take (a lease too long, off its map, a stamp far off) fails here
            msg = self.decode(sample, now_ns)
            if msg is None:
                continue
            assert isinstance(msg, Route)
            offset_ns = self.clock[0]
            if take(msg, now_ns=now_ns, received_wall_ns=sample.received_ns, clock_offset_ns=offset_ns):
                self.route_age_ns = max(0, sample.received_ns + self.clock[0] - msg.stamp_ns)
                log.debug("%s: accepted route %d (term %d)", self.robot_id, msg.seq, msg.term)

    def others_near(self, now_ns: int, x_m: float, y_m: float, reach_m: float) -> FloatArray:
        """Take the other robots' news, then those within `reach_m` of (x_m, y_m): (K, 3) rows (x_m, y_m,
        radius_m)."""
        samples = self._others_inbox.drain()
        if self._from_view:
            self._take_fleet_view(samples, now_ns)
        else:
            self._take_poses(samples, now_ns)
        return self.others.within(x_m, y_m, reach_m, now_ns)

    def _take_poses(self, samples: list[Received], now_ns: int) -> None:
        """Take the other robots' newest positions; only the newest sample per key is decoded."""
        poses: dict[str, tuple[float, float, float]] = {}
        seen: set[str] = set()
        for sample in reversed(samples):
            if sample.key in seen or sample.key == self._own_pose_key:
                continue
            try:
                msg = _decode_shared(sample.key, sample.payload, self._area_bounds)
            except DecodeError as err:
                self._rejects.add(sample.key, err)
                continue
            seen.add(sample.key)
            assert isinstance(msg, Pose)
            radius_m = self._radius_by_id.get(msg.robot_id, DEFAULT_ROBOT_RADIUS_M)
            poses[msg.robot_id] = (msg.x_m, msg.y_m, radius_m)
        self.others.take_poses(poses, now_ns)

    def _take_fleet_view(self, samples: list[Received], now_ns: int) -> None:
        """Take the other robots from the newest valid FleetView (own entry skipped); a robot missing from
        it stays until `pose_max_age_s` passes without news of it, as with poses."""
        for sample in reversed(samples):
            try:
                view = _view_snapshot(sample.key, sample.payload, self._area_bounds, self._max_radius_m)
            except DecodeError as err:
                self._rejects.add(sample.key, err)
                continue
            self.others.take_view(view, now_ns)
            return

    @property
    def routes_queued(self) -> int:
        """Route samples received and not yet taken."""
        return len(self._route_inbox)

    @property
    def others_queued(self) -> int:
        """Samples of the other robots' positions received and not yet taken."""
        return len(self._others_inbox)

    # --- outputs ----------------------------------------------------------------------------------------

    def publish_pose(self, pose: Pose) -> None:
        self._pose_pub.put(encode(pose))

    def publish_status(self, status: Status) -> None:
        self._status_pub.put(encode(status))


__all__ = ["MAX_OTHER_RADIUS_M", "FleetLink", "RouteTaker"]
