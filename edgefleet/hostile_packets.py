"""The hostile peer's packets (edgefleet.hostile): pure functions, each returning (key, payload bytes).

Every payload is well-formed MessagePack shaped like its schema (shared.messages), so a receiver that
checks the schema alone takes it: `shared.codec.encode` of a struct where the struct takes the value, else
`msgpack.packb` of a plain dict with the struct's fields (forged routes always: a `Route` may refuse such
values at construction)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import msgpack
import msgspec

from edgefleet.hostile_aim import Point, wall_clearing_ends
from shared.codec import encode
from shared.keys import Keys
from shared.maps.grid import OccupancyGrid
from shared.messages import SCHEMA_VERSION, Message, Pose, Route, Sightings, Status

Packet = tuple[str, bytes]
"""One message to send: (key, payload bytes)."""

BEYOND_RANGE_M = 20.0  # beyond-range sightings put their hits at least this far from their origin
GHOST_ID = "ghost"
FAR_SEQ = 2**62
OFF_MAP_M = 1e6
FORGED_GOAL_ID = "hostile"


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


__all__ = [
    "FAR_SEQ",
    "GHOST_ID",
    "ROUTE_VARIANTS",
    "Packet",
    "beyond_range_hits",
    "beyond_range_sightings",
    "far_ahead_pose",
    "far_ahead_status",
    "far_origin_sightings",
    "flood_sightings",
    "forged_route",
    "forged_routes",
    "ghost_sightings",
    "message_payload",
    "plain_payload",
    "sightings",
]
