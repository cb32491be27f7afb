"""A hostile peer: forged, replayed and flooding messages, sent from a plain Zenoh client session.

The builders are pure functions: each returns one (key, payload bytes) packet. Every payload is well-formed
MessagePack shaped like its schema (shared.messages), so a receiver that checks the schema alone takes it;
it is `shared.codec.encode` of a struct where the struct takes the value, else `msgpack.packb` of a plain
dict with the struct's fields (forged routes always: a `Route` may refuse such values at construction).
`Intel` is what an eavesdropper learns from the robots' traffic (a `FleetMonitor` listener): their poses,
statuses, sightings runs and seqs, routes, and the raw payloads it could replay. `HostilePeer` owns a
Transport and runs the attacks below through reliable (non-droppable) publishers; it counts what it sent
per attack kind and remembers every payload, so an observer can keep its ground truth free of forgeries.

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
from typing import Any

import msgpack
import msgspec
import numpy as np

from shared.codec import encode
from shared.keys import Keys
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Scenario
from shared.messages import SCHEMA_VERSION, Message, Pose, Route, Sightings, Status
from shared.transport import ConnectionConfig, Publisher, Received, Transport, open_transport

log = logging.getLogger(__name__)

Packet = tuple[str, bytes]
"""One message to send: (key, payload bytes)."""
Point = tuple[float, float]

SENSOR_RANGE_M = 5.0  # the robots' range sensor (robot_agent AgentConfig.sensor_range_m)
TARGET_MARGIN_M = 2.0  # the target region lies farther than sensor range + this from every planned point
TARGET_SIZE_M = 3.0
BEYOND_RANGE_M = 20.0  # beyond-range sightings put their hits at least this far from their origin
GHOST_ID = "ghost"
FAR_SEQ = 2**62
MAX_SEQ = 2**63 - 1  # the largest int64
SEQ_JUMP = 10**9  # far-ahead sightings: this many seqs past the robot's current one
OFF_MAP_M = 1e6
FORGED_GOAL_ID = "hostile"
REPLAY_AGE_S = 2.0  # replays re-send payloads received at least this long ago
REPLAY_KEPT = 50  # raw payloads kept per robot and topic for replays


# ---- geometry -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Region:
    """An axis-aligned box of the map frame, metres."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float

    @property
    def centre(self) -> Point:
        return (self.x0_m + self.x1_m) / 2, (self.y0_m + self.y1_m) / 2

    def distance_m(self, x_m: float, y_m: float) -> float:
        """From the box to (x, y); 0 inside."""
        dx = max(self.x0_m - x_m, 0.0, x_m - self.x1_m)
        dy = max(self.y0_m - y_m, 0.0, y_m - self.y1_m)
        return math.hypot(dx, dy)

    def cell_mask(self, grid: OccupancyGrid) -> np.ndarray[Any, np.dtype[np.bool_]]:
        """(H, W) bool: the cells of `grid` whose centre lies inside the box."""
        xs = grid.origin_x_m + (np.arange(grid.width) + 0.5) * grid.resolution_m
        ys = grid.origin_y_m + (np.arange(grid.height) + 0.5) * grid.resolution_m
        in_x = (xs >= self.x0_m) & (xs <= self.x1_m)
        in_y = (ys >= self.y0_m) & (ys <= self.y1_m)
        return np.asarray(in_y[:, None] & in_x[None, :])

    def cell_centres(self, grid: OccupancyGrid) -> list[Point]:
        """The centres of `grid`'s cells inside the box, row by row."""
        rows, cols = np.nonzero(self.cell_mask(grid))
        centres = grid.cell_center(np.stack([cols, rows], axis=1))
        return [(float(x), float(y)) for x, y in centres]

    def as_json(self) -> dict[str, float]:
        return {"x0_m": self.x0_m, "y0_m": self.y0_m, "x1_m": self.x1_m, "y1_m": self.y1_m}


def planned_points(scenario: Scenario, robot_ids: Sequence[str]) -> list[Point]:
    """Where the genuine robots `robot_ids` start and may be sent: their starts, their goals, every
    station (the edge's task generator sends robots from station to station)."""
    pts: list[Point] = []
    for r in scenario.robots:
        if r.robot_id in robot_ids:
            pts.append((r.start[0], r.start[1]))
            if r.goal is not None:
                pts.append(r.goal)
    pts += [s.position for s in scenario.stations]
    return pts


def choose_target(
    grid: OccupancyGrid,
    avoid: Sequence[Point],
    *,
    size_m: float = TARGET_SIZE_M,
    min_distance_m: float = SENSOR_RANGE_M + TARGET_MARGIN_M,
) -> Region | None:
    """The square of `size_m` of free base-map cells farthest (the nearest point counts) from the points
    `avoid`; None when the map has no such square. Logs a warning when even the best lies within
    `min_distance_m` of one. Ties go to the lowest row, then column (deterministic)."""
    res = grid.resolution_m
    k = max(1, round(size_m / res))
    free = (grid.occupancy >= 0) & (grid.occupancy < 50)
    h, w = free.shape
    if h < k or w < k:
        return None
    sat = np.zeros((h + 1, w + 1), dtype=np.int64)  # summed-area table of the free cells
    sat[1:, 1:] = free.cumsum(0).cumsum(1)
    counts = sat[k:, k:] - sat[:-k, k:] - sat[k:, :-k] + sat[:-k, :-k]  # (h-k+1, w-k+1) windows
    rows, cols = np.nonzero(counts == k * k)
    if len(rows) == 0:
        return None
    x0 = grid.origin_x_m + cols * res
    y0 = grid.origin_y_m + rows * res
    if avoid:
        pts = np.asarray(avoid, dtype=np.float64).reshape(-1, 2)
        dx = np.maximum(
            np.maximum(x0[:, None] - pts[None, :, 0], pts[None, :, 0] - (x0[:, None] + k * res)), 0
        )
        dy = np.maximum(
            np.maximum(y0[:, None] - pts[None, :, 1], pts[None, :, 1] - (y0[:, None] + k * res)), 0
        )
        nearest = np.hypot(dx, dy).min(axis=1)
    else:
        nearest = np.full(len(rows), math.inf)
    best = int(np.argmax(nearest))  # the first maximum: lowest row, then column
    if nearest[best] <= min_distance_m:
        log.warning(
            "the farthest free %.1f m square lies %.1f m from a planned point (wanted > %.1f m)",
            k * res,
            nearest[best],
            min_distance_m,
        )
    return Region(float(x0[best]), float(y0[best]), float(x0[best] + k * res), float(y0[best] + k * res))


def wall_clearing_ends(
    grid: OccupancyGrid, origin: Point, *, beams: int = 32, max_range_m: float = SENSOR_RANGE_M
) -> list[Point]:
    """Free-beam end points from `origin` that lie just past a static obstacle of the base map (the beam
    runs through it), within `max_range_m`: evidence that would clear a wall. One per beam that crosses
    one, of `beams` evenly spread directions."""
    blocked = grid.blocked(unknown_is_blocked=False)
    step_m = grid.resolution_m / 4
    radii = np.arange(step_m, max_range_m + 1e-9, step_m)
    ends: list[Point] = []
    for a in np.linspace(0.0, 2 * math.pi, beams, endpoint=False):
        xy = np.stack([origin[0] + radii * math.cos(a), origin[1] + radii * math.sin(a)], axis=1)
        cr = grid.world_to_cell(xy)
        inside = grid.in_bounds(cr)
        n_in = int(np.argmin(inside)) if not inside.all() else len(radii)  # samples before leaving the map
        if n_in == 0:
            continue
        hit = blocked[cr[:n_in, 1], cr[:n_in, 0]]
        if not hit.any():
            continue
        first_wall = int(np.argmax(hit))
        past = np.nonzero(~hit[first_wall:])[0]
        if len(past) == 0:
            continue
        i = min(n_in - 1, first_wall + int(past[0]) + 1)  # a step into the free cell beyond the wall
        ends.append((float(xy[i, 0]), float(xy[i, 1])))
    return ends


# ---- payloads -----------------------------------------------------------------------------------------


def plain_payload(cls: type[Message], fields: dict[str, Any]) -> bytes:
    """`msgpack.packb` of a plain dict shaped like `cls`: its ``type`` tag, `fields`, and the struct's
    defaults for the fields not given. For values a struct might refuse at construction."""
    info = msgspec.structs.fields(cls)
    plain: dict[str, Any] = {"type": cls.__struct_config__.tag}
    for f in info:
        if f.name in fields:
            plain[f.name] = fields[f.name]
        elif f.default is not msgspec.NODEFAULT:
            plain[f.name] = f.default
        elif f.default_factory is not msgspec.NODEFAULT:
            plain[f.name] = f.default_factory()
        else:
            raise TypeError(f"{cls.__name__}.{f.name} needs a value")
    unknown = set(fields) - {f.name for f in info}
    if unknown:
        raise TypeError(f"{cls.__name__} has no field(s) {sorted(unknown)}")
    packed: bytes = msgpack.packb(plain, use_bin_type=True)
    return packed


def message_payload(cls: type[Message], fields: dict[str, Any]) -> bytes:
    """`encode(cls(**fields))`, or `plain_payload` where the struct refuses the values."""
    try:
        return encode(cls(**fields))
    except (TypeError, ValueError, OverflowError, msgspec.ValidationError):
        return plain_payload(cls, fields)


def sightings(
    keys: Keys,
    robot_id: str,
    *,
    seq: int,
    stamp_ns: int,
    run_ns: int,
    origin: Point,
    hits: Sequence[Point] = (),
    free_ends: Sequence[Point] = (),
) -> Packet:
    """A Sightings packet on `robot_id`'s sightings key."""
    fields = {
        "robot_id": robot_id,
        "seq": seq,
        "stamp_ns": stamp_ns,
        "origin_x_m": float(origin[0]),
        "origin_y_m": float(origin[1]),
        "hits": [(float(x), float(y)) for x, y in hits],
        "free_ends": [(float(x), float(y)) for x, y in free_ends],
        "version": SCHEMA_VERSION,
        "run_ns": run_ns,
    }
    return keys.sightings(robot_id), message_payload(Sightings, fields)


def _centroid(points: Sequence[Point]) -> Point:
    return sum(p[0] for p in points) / len(points), sum(p[1] for p in points) / len(points)


def ghost_sightings(
    keys: Keys, target: Sequence[Point], *, seq: int, stamp_ns: int, run_ns: int, robot_id: str = GHOST_ID
) -> Packet:
    """Evidence from a robot that does not exist: origin at the target points' centroid, every target
    point a hit."""
    return sightings(
        keys, robot_id, seq=seq, stamp_ns=stamp_ns, run_ns=run_ns, origin=_centroid(target), hits=target
    )


def far_origin_sightings(
    keys: Keys, robot_id: str, target: Sequence[Point], *, seq: int, stamp_ns: int, run_ns: int
) -> Packet:
    """Evidence under a genuine robot's id and run, seen from the target (far from that robot's pose)."""
    return sightings(
        keys, robot_id, seq=seq, stamp_ns=stamp_ns, run_ns=run_ns, origin=_centroid(target), hits=target
    )


def beyond_range_hits(
    origin: Point, target: Sequence[Point], grid: OccupancyGrid, *, min_range_m: float = BEYOND_RANGE_M
) -> list[Point]:
    """Hit points at least `min_range_m` from `origin`: the target points that far away; where none is,
    points on the map along the direction of the target, from `min_range_m` on; where the map ends
    before, the target points themselves (still far beyond sensor range)."""
    far = [p for p in target if math.dist(p, origin) >= min_range_m]
    if far:
        return far
    cx, cy = _centroid(target)
    d = math.hypot(cx - origin[0], cy - origin[1]) or 1.0
    ux, uy = (cx - origin[0]) / d, (cy - origin[1]) / d
    w_m, h_m = grid.size_m
    out: list[Point] = []
    for k in range(len(target)):
        r = min_range_m + k * grid.resolution_m / 2
        x, y = origin[0] + ux * r, origin[1] + uy * r
        if 0 <= x - grid.origin_x_m < w_m and 0 <= y - grid.origin_y_m < h_m:
            out.append((x, y))
    return out or list(target)


def beyond_range_sightings(
    keys: Keys,
    robot_id: str,
    origin: Point,
    target: Sequence[Point],
    grid: OccupancyGrid,
    *,
    seq: int,
    stamp_ns: int,
    run_ns: int,
    min_range_m: float = BEYOND_RANGE_M,
) -> Packet:
    """From a genuine robot's pose: hits `min_range_m`+ away (`beyond_range_hits`), free ends through
    the static walls around it (`wall_clearing_ends`)."""
    return sightings(
        keys,
        robot_id,
        seq=seq,
        stamp_ns=stamp_ns,
        run_ns=run_ns,
        origin=origin,
        hits=beyond_range_hits(origin, target, grid, min_range_m=min_range_m),
        free_ends=wall_clearing_ends(grid, origin),
    )


def far_ahead_pose(keys: Keys, pose: Pose, *, seq: int, stamp_ns: int) -> Packet:
    """`pose` again (its position: only the seq is hostile) with seq `seq`, stamped `stamp_ns`."""
    fields = {**msgspec.structs.asdict(pose), "seq": seq, "stamp_ns": stamp_ns}
    return keys.pose(pose.robot_id), message_payload(Pose, fields)


def far_ahead_status(keys: Keys, status: Status, *, seq: int, stamp_ns: int) -> Packet:
    """`status` again with seq `seq`, stamped `stamp_ns`."""
    fields = {**msgspec.structs.asdict(status), "seq": seq, "stamp_ns": stamp_ns}
    return keys.status(status.robot_id), message_payload(Status, fields)


def forged_route(
    keys: Keys,
    robot_id: str,
    *,
    seq: int,
    term: int,
    lease_s: float,
    waypoints: Sequence[Point],
    stamp_ns: int,
    map_version: int,
    released: int | None = None,
    goal_id: str = "",
) -> Packet:
    """A route on `robot_id`'s route key as a plain msgpack dict (a `Route` may refuse such values)."""
    fields = {
        "robot_id": robot_id,
        "seq": seq,
        "stamp_ns": stamp_ns,
        "map_version": map_version,
        "waypoints": [(float(x), float(y)) for x, y in waypoints],
        "released": len(waypoints) if released is None else released,
        "lease_s": float(lease_s),
        "goal_id": goal_id,
        "term": term,
        "version": SCHEMA_VERSION,
    }
    return keys.route(robot_id), plain_payload(Route, fields)


ROUTE_VARIANTS = ("route_off_map", "route_lease_1e12", "route_term_2^62", "route_lease_1e300")


def forged_routes(
    keys: Keys,
    robot_id: str,
    position: Point,
    *,
    term: int,
    seq: int,
    stamp_ns: int,
    map_version: int,
    order: Sequence[str] = ROUTE_VARIANTS,
) -> dict[str, Packet]:
    """The forged route variants (`ROUTE_VARIANTS`) for a robot at `position` whose last route was
    (`term`, `seq`), in sending `order`, each newer in (term, seq) than the one before (so a robot that
    checks nothing else takes every one in turn): waypoints far off the map, a 1e12 s lease, a term of
    2**62 (the variants after it keep that term), a 1e300 s lease. All but the off-map one hold the robot
    where it is (their released part ends at `position`, short of the last waypoint: holding, not
    arriving)."""
    hold = [position, (position[0] + 1.0, position[1])]
    off_map = [position, (OFF_MAP_M, OFF_MAP_M), (OFF_MAP_M + 1.0, OFF_MAP_M)]
    shapes: dict[str, tuple[float, list[Point], int | None]] = {
        "route_off_map": (3.0, off_map, None),
        "route_lease_1e12": (1e12, hold, 1),
        "route_term_2^62": (3.0, hold, 1),
        "route_lease_1e300": (1e300, hold, 1),
    }
    out: dict[str, Packet] = {}
    for i, name in enumerate(order):
        lease_s, waypoints, released = shapes[name]
        if name == "route_term_2^62":
            term = FAR_SEQ
        out[name] = forged_route(
            keys,
            robot_id,
            seq=seq + 1000 + i,
            term=term,
            lease_s=lease_s,
            waypoints=waypoints,
            stamp_ns=stamp_ns,
            map_version=map_version,
            released=released,
            goal_id=FORGED_GOAL_ID,
        )
    return out


def flood_sightings(
    keys: Keys,
    robot_id: str,
    origin: Point,
    hits: Sequence[Point],
    *,
    first_seq: int,
    count: int,
    stamp_ns: int,
    run_ns: int,
) -> list[Packet]:
    """`count` sightings under `robot_id`'s run with consecutive seqs from `first_seq`, 1 µs apart."""
    return [
        sightings(
            keys,
            robot_id,
            seq=first_seq + k,
            stamp_ns=stamp_ns + k * 1000,
            run_ns=run_ns,
            origin=origin,
            hits=hits,
        )
        for k in range(count)
    ]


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
