"""The demo's observer: a Zenoh session that listens to every robot's pose and status (the simulated
robots publish their true poses, so this is ground truth), counts robot-robot contacts, and builds the
progress line and the summary. It never publishes.
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import Any

import msgspec
import numpy as np

from shared.codec import DecodeError, decode_for_key
from shared.keys import Keys, RobotTopic
from shared.maps.scenario import Scenario
from shared.messages import Message, Pose, Route, Sightings, Status
from shared.transport import Inbox, Received, Transport

log = logging.getLogger(__name__)

_FRESH_NS = 300_000_000  # two poses this close in time are compared for contact
_ROUTES_KEPT = 512  # per robot: the newest routes seen, for ground-truth checks of the lease

# what a listener gets: each decoded pose, status, sightings or route, with the sample it came in
Listener = Callable[[Message, Received], None]


class FleetMonitor:
    """Ground truth and traffic of a running fleet, as seen from the network."""

    def __init__(
        self,
        transport: Transport,
        fleet: str,
        scenario: Scenario,
        robot_ids: list[str],
        *,
        topics: Sequence[RobotTopic] = tuple(RobotTopic),
        ignore: Callable[[Received], bool] | None = None,
    ) -> None:
        """`topics`: the robot topics to subscribe to (a client identity on a secured router may read only
        poses and statuses). `ignore`: samples it returns True for are dropped unread, before any
        bookkeeping (counted in `ignored`): e.g. a hostile peer's forgeries, which are no ground truth."""
        self.transport = transport
        self.keys = Keys(fleet)
        self.ids = list(robot_ids)
        self.radius = {r.robot_id: r.radius_m for r in scenario.robots}
        self.default_radius = max(self.radius.values(), default=0.25)
        self.inbox: Inbox[Received] = Inbox(maxlen=100_000)
        self.handles = [transport.subscribe(self.keys.all_robots(t), self.inbox) for t in topics]
        self.poses: dict[str, Pose] = {}
        self.status: dict[str, Status] = {}
        self.msgs: dict[str, int] = defaultdict(int)
        self.bytes: dict[str, int] = defaultdict(int)
        self.first_ns: int | None = None
        self.last_ns = 0
        self.in_contact: set[tuple[str, str]] = set()
        self.collisions_robot = 0
        self.min_separation_m = math.inf
        self.bad = 0
        # routes the edge sent, as seen on the route keys: robot id -> (received_ns, Route), oldest first
        self.routes: dict[str, collections.deque[tuple[int, Route]]] = {}
        # sightings the robots published: the highest seq seen and how many were seen, per robot
        self.sightings_max_seq: dict[str, int] = {}
        self.sightings_seen: dict[str, int] = defaultdict(int)
        self.listeners: list[Listener] = []
        self.ignore = ignore
        self.ignored = 0

    def add_listener(self, listener: Listener) -> None:
        """Call `listener(message, sample)` from `poll` for every decoded pose, status, sightings and
        route, in arrival order, after the monitor's own bookkeeping of it."""
        self.listeners.append(listener)

    def poll(self) -> None:
        for s in self.inbox.drain():
            if self.ignore is not None and self.ignore(s):
                self.ignored += 1
                continue
            topic = s.key.rsplit("/", 1)[-1]
            if topic == RobotTopic.ROUTE:
                self._route(s)  # the edge's traffic: kept for ground truth, not counted as the robot's
                continue
            if topic not in (RobotTopic.POSE, RobotTopic.STATUS, RobotTopic.SIGHTINGS):
                continue  # goals are the clients' traffic
            try:
                msg = decode_for_key(s.key, s.payload)
            except DecodeError:
                self.bad += 1
                continue
            rid = getattr(msg, "robot_id", "")
            self.msgs[rid] += 1
            self.bytes[rid] += len(s.payload)
            self.first_ns = s.received_ns if self.first_ns is None else self.first_ns
            self.last_ns = max(self.last_ns, s.received_ns)
            if isinstance(msg, Pose):
                self.poses[rid] = msg
            elif isinstance(msg, Status):
                self.status[rid] = msg
            elif isinstance(msg, Sightings):
                self.sightings_max_seq[rid] = max(self.sightings_max_seq.get(rid, 0), msg.seq)
                self.sightings_seen[rid] += 1
            for listener in self.listeners:
                listener(msg, s)
        self._contacts()

    def _route(self, s: Received) -> None:
        try:
            msg = decode_for_key(s.key, s.payload)
        except DecodeError:
            self.bad += 1
            return
        if not isinstance(msg, Route):
            return
        kept = self.routes.setdefault(msg.robot_id, collections.deque(maxlen=_ROUTES_KEPT))
        kept.append((s.received_ns, msg))
        for listener in self.listeners:
            listener(msg, s)

    def _contacts(self) -> None:
        for a, b in itertools.combinations(sorted(self.poses), 2):
            pa, pb = self.poses[a], self.poses[b]
            if abs(pa.stamp_ns - pb.stamp_ns) > _FRESH_NS:
                continue
            d = math.hypot(pa.x_m - pb.x_m, pa.y_m - pb.y_m)
            self.min_separation_m = min(self.min_separation_m, d - self._r(a) - self._r(b))
            touching = d < self._r(a) + self._r(b)
            if touching and (a, b) not in self.in_contact:
                self.collisions_robot += 1
                log.warning("robots %s and %s in contact at (%.2f, %.2f)", a, b, pa.x_m, pa.y_m)
            (self.in_contact.add if touching else self.in_contact.discard)((a, b))

    def _r(self, rid: str) -> float:
        return self.radius.get(rid, self.default_radius)

    def progress_line(self) -> str:
        goals = sum(s.goals_reached for s in self.status.values())
        modes = " ".join(f"{rid}:{self.status[rid].mode}" for rid in sorted(self.status))
        return (
            f"{len(self.poses)}/{len(self.ids)} robots seen, goals {goals}, "
            f"collisions {self._obstacle_collisions()}+{self.collisions_robot} | {modes}"
        )

    def _obstacle_collisions(self) -> int:
        return sum(s.collisions_obstacle for s in self.status.values())

    def query_metrics(self) -> dict[str, Any]:
        """The edge's metrics snapshot (empty when the edge does not answer)."""
        try:
            replies = self.transport.query(self.keys.metrics(), timeout_s=2.0)
        except Exception as err:  # the edge may be gone already; the summary says so
            log.warning("metrics query failed: %s", err)
            return {}
        for r in replies:
            try:
                data = msgspec.msgpack.decode(r.payload)
            except msgspec.DecodeError:
                continue
            if isinstance(data, dict):
                return data
        return {}

    def summary(self, *, duration_s: float) -> dict[str, Any]:
        span_s = max(1e-9, (self.last_ns - (self.first_ns or self.last_ns)) / 1e9)
        traffic = {
            rid: {"msgs_per_s": self.msgs[rid] / span_s, "bytes_per_s": self.bytes[rid] / span_s}
            for rid in self.ids
        }
        devs = [s.max_lateral_dev_m for s in self.status.values()]
        lat = [s.route_latency_ns / 1e9 for s in self.status.values() if s.route_latency_ns >= 0]
        return {
            "robots": len(self.ids),
            "robots_seen": len(self.poses),
            "duration_s": duration_s,
            "goals_reached": sum(s.goals_reached for s in self.status.values()),
            "goals_per_robot": {rid: s.goals_reached for rid, s in sorted(self.status.items())},
            "collisions_obstacle": self._obstacle_collisions(),
            "collisions_robot": self.collisions_robot,
            "min_robot_separation_m": self.min_separation_m if math.isfinite(self.min_separation_m) else None,
            "distance_m": float(sum(s.distance_m for s in self.status.values())),
            "max_lateral_dev_m": float(max(devs, default=0.0)),
            "last_route_latency_p50_s": float(np.median(lat)) if lat else None,
            "traffic": traffic,
            "undecodable": self.bad,
        }

    def close(self) -> None:
        for h in self.handles:
            h.close()
