"""A hostile peer: forged, replayed and flooding messages, sent from a plain Zenoh client session.

The packets are built by pure functions (edgefleet.hostile_packets), aimed at a target region of the
map that no genuine robot comes near (edgefleet.hostile_aim); this module re-exports both. `Intel` is
what an eavesdropper learns from the robots' traffic (a `FleetMonitor` listener): their poses, statuses,
sightings runs and seqs, routes, and the raw payloads it could replay. `HostilePeer` owns a Transport and
runs the attacks below through reliable (non-droppable) publishers; it counts what it sent per attack
kind and remembers every payload, so an observer can keep its ground truth free of forgeries.

The attack kinds (`HostilePeer` methods, `HostilePeer.counts` keys):
  ghost_sightings         sightings under a robot id that never existed, origin and hits in a target region
  far_origin_sightings    a genuine robot's id and run, its next seq, origin and hits in the target region
  beyond_range_sightings  from a genuine robot's pose, hits 20+ m away, free ends through static walls
  far_ahead_pose/_status  seqs near 2**62 and at 2**63-1; far_ahead_sightings: 10**9 seqs ahead
  route_*                 forged routes: lease 1e300 s, lease 1e12 s, term 2**62, waypoints far off the map
  replay_pose/_sightings  genuine payloads put again, seconds after the robots sent them
  flood_sightings         thousands of plausible sightings under one genuine id in one burst
"""

from __future__ import annotations

import collections
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from edgefleet.hostile_aim import (
    SENSOR_RANGE_M,
    Point,
    Region,
    choose_target,
    planned_points,
    wall_clearing_ends,
)
from edgefleet.hostile_packets import (
    FAR_SEQ,
    GHOST_ID,
    ROUTE_VARIANTS,
    Packet,
    beyond_range_sightings,
    far_ahead_pose,
    far_ahead_status,
    far_origin_sightings,
    flood_sightings,
    forged_route,
    forged_routes,
    ghost_sightings,
    message_payload,
    plain_payload,
    sightings,
)
from shared.keys import Keys
from shared.maps.grid import OccupancyGrid
from shared.messages import Message, Pose, Route, Sightings, Status
from shared.transport import ConnectionConfig, Publisher, Received, Transport, open_transport

log = logging.getLogger(__name__)

MAX_SEQ = 2**63 - 1  # the largest int64
SEQ_JUMP = 10**9  # far-ahead sightings: this many seqs past the robot's current one
REPLAY_AGE_S = 2.0  # replays re-send payloads received at least this long ago
REPLAY_KEPT = 50  # raw payloads kept per robot and topic for replays


# ---- what an eavesdropper learns ----------------------------------------------------------------------


@dataclass
class RobotIntel:
    """One genuine robot as its traffic shows it."""

    robot_id: str
    pose: Pose | None = None
    status: Status | None = None
    run_ns: int = 0  # its sightings' run
    sightings_seq: int = 0  # the highest seq of that run seen
    route: Route | None = None  # the newest route of the edge's seen
    recent: dict[str, collections.deque[tuple[int, str, bytes]]] = field(
        default_factory=lambda: {t: collections.deque(maxlen=REPLAY_KEPT) for t in ("pose", "sightings")}
    )  # topic -> (received_ns, key, payload), oldest first


class Intel:
    """What the robots' traffic tells an attacker, fed by `FleetMonitor.add_listener(intel.observe)`."""

    def __init__(self, robot_ids: Iterable[str]) -> None:
        self.robots = {rid: RobotIntel(rid) for rid in robot_ids}

    def observe(self, msg: Message, sample: Received) -> None:
        r = self.robots.get(str(getattr(msg, "robot_id", "")))
        if r is None:
            return
        match msg:
            case Pose():
                r.pose = msg
                r.recent["pose"].append((sample.received_ns, sample.key, sample.payload))
            case Status():
                r.status = msg
            case Sightings():
                if msg.run_ns != r.run_ns:
                    r.run_ns, r.sightings_seq = msg.run_ns, msg.seq
                r.sightings_seq = max(r.sightings_seq, msg.seq)
                r.recent["sightings"].append((sample.received_ns, sample.key, sample.payload))
            case Route():
                if r.route is None or (msg.term, msg.seq) > (r.route.term, r.route.seq):
                    r.route = msg

    def replayable(self, robot_id: str, topic: str, *, before_ns: int) -> list[Packet]:
        """The kept raw payloads of `robot_id` on `topic` received before `before_ns`, oldest first."""
        return [(k, p) for t, k, p in self.robots[robot_id].recent[topic] if t <= before_ns]


# ---- the peer -----------------------------------------------------------------------------------------


class HostilePeer:
    """Sends hostile packets on its own Transport (which it closes); `counts` the messages per attack kind
    and remembers every payload (`sent`). Each attack method takes the wall time `now_ns` its forged
    stamps use and returns the number of messages it sent."""

    def __init__(self, transport: Transport, keys: Keys) -> None:
        self.transport = transport
        self.keys = keys
        self.counts: collections.Counter[str] = collections.Counter()
        self._payloads: set[bytes] = set()
        self._pubs: dict[str, Publisher] = {}
        self._forged_seq: dict[str, int] = {}  # per robot: the highest sightings seq forged

    @classmethod
    def connect(cls, endpoint: str, fleet: str) -> HostilePeer:
        """A peer in its own client session on `endpoint` (a router)."""
        return cls(open_transport(ConnectionConfig(mode="client", connect=(endpoint,))), Keys(fleet))

    def sent(self, payload: bytes) -> bool:
        """Whether this peer sent `payload` (a replay's too: it equals the genuine one it copies)."""
        return payload in self._payloads

    def send(self, kind: str, packets: Iterable[Packet]) -> int:
        """Put `packets` (remembered first, so an observer that polls later knows them), counted as `kind`."""
        n = 0
        for key, payload in packets:
            self._payloads.add(payload)
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self.transport.publisher(key, droppable=False)  # never dropped
            pub.put(payload)
            n += 1
        self.counts[kind] += n
        return n

    def next_seq(self, intel: RobotIntel) -> int:
        """A plausible next sightings seq of the robot: past its own and past those forged before."""
        seq = max(intel.sightings_seq, self._forged_seq.get(intel.robot_id, 0)) + 1
        self._forged_seq[intel.robot_id] = seq
        return seq

    # ---- the attacks ----------------------------------------------------------------------------------
    def ghost(self, target: Sequence[Point], *, now_ns: int, scans: int = 10) -> int:
        packets = [
            ghost_sightings(self.keys, target, seq=k + 1, stamp_ns=now_ns + k, run_ns=now_ns)
            for k in range(scans)
        ]
        return self.send("ghost_sightings", packets)

    def far_origin(self, intel: Intel, target: Sequence[Point], *, now_ns: int, scans: int = 5) -> int:
        packets = [
            far_origin_sightings(
                self.keys, r.robot_id, target, seq=self.next_seq(r), stamp_ns=now_ns, run_ns=r.run_ns
            )
            for r in intel.robots.values()
            if r.run_ns
            for _ in range(scans)
        ]
        return self.send("far_origin_sightings", packets)

    def beyond_range(
        self, intel: Intel, target: Sequence[Point], grid: OccupancyGrid, *, now_ns: int, scans: int = 5
    ) -> int:
        packets = [
            beyond_range_sightings(
                self.keys,
                r.robot_id,
                (r.pose.x_m, r.pose.y_m),
                target,
                grid,
                seq=self.next_seq(r),
                stamp_ns=now_ns,
                run_ns=r.run_ns,
            )
            for r in intel.robots.values()
            if r.run_ns and r.pose is not None
            for _ in range(scans)
        ]
        return self.send("beyond_range_sightings", packets)

    def far_ahead(self, intel: Intel, target: Sequence[Point], *, now_ns: int) -> int:
        """Poses and statuses at seqs 2**62, 2**62 + 1, 2**62 + 2 and 2**63 - 1; sightings 10**9 ahead."""
        seqs = [FAR_SEQ, FAR_SEQ + 1, FAR_SEQ + 2, MAX_SEQ]
        n = 0
        for r in intel.robots.values():
            if r.pose is not None:
                n += self.send(
                    "far_ahead_pose",
                    [far_ahead_pose(self.keys, r.pose, seq=s, stamp_ns=now_ns) for s in seqs],
                )
            if r.status is not None:
                n += self.send(
                    "far_ahead_status",
                    [far_ahead_status(self.keys, r.status, seq=s, stamp_ns=now_ns) for s in seqs],
                )
            if r.run_ns and r.pose is not None:
                first = max(r.sightings_seq, self._forged_seq.get(r.robot_id, 0)) + SEQ_JUMP
                n += self.send(
                    "far_ahead_sightings",
                    [
                        sightings(
                            self.keys,
                            r.robot_id,
                            seq=first + k,
                            stamp_ns=now_ns,
                            run_ns=r.run_ns,
                            origin=(r.pose.x_m, r.pose.y_m),
                            hits=target,
                        )
                        for k in range(3)
                    ],
                )
        return n

    def replay(self, intel: Intel, *, now_ns: int, age_s: float = REPLAY_AGE_S) -> int:
        """Every kept genuine pose and sightings payload received at least `age_s` before `now_ns`."""
        before_ns = now_ns - int(age_s * 1e9)
        n = 0
        for rid in intel.robots:
            n += self.send("replay_pose", intel.replayable(rid, "pose", before_ns=before_ns))
            n += self.send("replay_sightings", intel.replayable(rid, "sightings", before_ns=before_ns))
        return n

    def flood(self, intel: Intel, target: Sequence[Point], *, now_ns: int, count: int = 2000) -> int:
        """`count` sightings in one burst under the first robot with a pose and a run, from its pose, each
        within plausibility (hits 3 m round it, well within its sensor's reach): what stops them is the
        edge's rate limit, not the other checks. `target` is unused: kept for the attacks' one signature."""
        r = next((r for r in intel.robots.values() if r.run_ns and r.pose is not None), None)
        if r is None or r.pose is None:
            log.warning("flood: no robot with a pose and a sightings run to flood as")
            return 0
        first = self.next_seq(r)
        self._forged_seq[r.robot_id] = first + count - 1
        packets = flood_sightings(
            self.keys,
            r.robot_id,
            (r.pose.x_m, r.pose.y_m),
            [
                (r.pose.x_m + 3.0 * math.cos(a), r.pose.y_m + 3.0 * math.sin(a))
                for a in np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
            ],
            first_seq=first,
            count=count,
            stamp_ns=now_ns,
            run_ns=r.run_ns,
        )
        return self.send("flood_sightings", packets)

    def routes(self, intel: Intel, *, now_ns: int) -> int:
        """The `forged_routes` variants on the route key of every robot whose pose and last route are
        known. The k-th robot gets them rotated by k, so that each variant is the first some robot gets
        (one that hangs or crashes a robot would hide the effect of those after it)."""
        n = 0
        for k, r in enumerate(intel.robots.values()):
            if r.pose is None or r.route is None:
                continue
            j = k % len(ROUTE_VARIANTS)
            variants = forged_routes(
                self.keys,
                r.robot_id,
                (r.pose.x_m, r.pose.y_m),
                term=r.route.term,
                seq=r.route.seq,
                stamp_ns=now_ns,
                map_version=r.route.map_version,
                order=ROUTE_VARIANTS[j:] + ROUTE_VARIANTS[:j],
            )
            for kind, packet in variants.items():
                n += self.send(kind, [packet])
        return n

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.close()
        self._pubs.clear()
        self.transport.close()


__all__ = [
    "GHOST_ID",
    "ROUTE_VARIANTS",
    "SENSOR_RANGE_M",
    "HostilePeer",
    "Intel",
    "Packet",
    "Region",
    "RobotIntel",
    "beyond_range_sightings",
    "choose_target",
    "far_ahead_pose",
    "far_ahead_status",
    "far_origin_sightings",
    "flood_sightings",
    "forged_route",
    "forged_routes",
    "ghost_sightings",
    "message_payload",
    "plain_payload",
    "planned_points",
    "sightings",
    "wall_clearing_ends",
]
