"""Strict MessagePack codec for every edgefleet message: decode against the schema, then check the values.

The edge never trusts a payload (design.md): any bytes given to `decode` yield a valid message or a
`DecodeError` whose `reason` is a short stable category for counting and logging once per cause; no other
exception escapes. Messages are MessagePack maps keyed by field name with a ``type`` tag, so a peer using
only the plain `msgpack` package can read and write them.
"""

from __future__ import annotations

import functools
import itertools
import math
import typing
from collections.abc import Sequence
from typing import Any, Final, TypeVar, overload

import msgspec

from shared.clock import MAX_CLOCK_OFFSET_NS
from shared.keys import EDGE_TOPIC_MESSAGE, MAX_NAME_CHARS, TOPIC_MESSAGE, EdgeTopic, RobotTopic, parse_key
from shared.keys import validate_robot_id as _validate_robot_id
from shared.messages import (
    SCHEMA_VERSION,
    FleetView,
    Goal,
    MapUpdate,
    Message,
    Pose,
    Route,
    Scan,
    Sightings,
    Status,
    WheelCommand,
)

MAX_PAYLOAD_BYTES: Final = 1 << 20
"""Default size limit of one payload; a full map larger than about 1 MiB needs a larger `max_bytes`."""
MAX_MAP_PAYLOAD_BYTES: Final = (1 << 20) + (1 << 16)
"""Default size limit of a payload on the map key: a full grid of `MAX_MAP_CELLS` cells plus headroom."""
MAX_WAYPOINTS: Final = 10_000
MAX_SIGHTING_POINTS: Final = 4096
"""Limit on `Sightings.hits` and on `Sightings.free_ends`, each."""
MAX_SCAN_BEAMS: Final = 4096
"""Limit on `Scan.ranges_m`."""
MAX_MAP_CELLS: Final = 1 << 20
"""Limit on a map's width·height and on the number of cells in a delta."""
MAX_FLEET_ROBOTS: Final = 4096
"""Limit on `FleetView.robots`."""
MAX_ID_CHARS: Final = MAX_NAME_CHARS
"""Limit on robot and goal ids."""
MAX_TEXT_CHARS: Final = 1024
"""Limit on free text (`Status.error`)."""
SUPPORTED_VERSIONS: Final = frozenset({SCHEMA_VERSION})

REASONS: Final = frozenset(
    {
        "oversize",  # payload larger than max_bytes
        "malformed",  # not one well-formed MessagePack value
        "schema",  # valid MessagePack, not a message: unknown tag/field, missing field, wrong field type
        "wrong_type",  # a valid message, but not the type the caller or key expects
        "bad_version",  # a schema version this code does not speak
        "not_finite",  # NaN or infinity in a float field
        "too_long",  # a list or string over its limit
        "bad_id",  # a robot id that is not a valid name (shared.keys)
        "out_of_range",  # a number or index outside its allowed range
        "id_mismatch",  # the robot id in the key differs from the one in the message
        "bad_key",  # a key that is not an edgefleet key carrying a message
    }
)
"""Every value `DecodeError.reason` takes."""

_M = TypeVar("_M", Pose, Sightings, Status, Goal, Route, MapUpdate, Scan, WheelCommand, FleetView)

_SHOWN_CHARS: Final = 40
_OCCUPANCY_MIN: Final = -1  # ROS: -1 unknown, 0 free .. 100 occupied
_OCCUPANCY_MAX: Final = 100
# int8 occupancy as unsigned bytes: 0..100 and 0xFF (-1)
_VALID_GRID_BYTES: Final = bytes([*range(_OCCUPANCY_MAX + 1), 0xFF])

_ENCODER: Final = msgspec.msgpack.Encoder()
_DECODER: Final = msgspec.msgpack.Decoder(Message)
_PLAIN_DECODER: Final = msgspec.msgpack.Decoder(dict[str, Any])
_MESSAGE_TYPES: Final[tuple[type[Message], ...]] = typing.get_args(Message)
_TYPED_DECODERS: Final[dict[type[Message], msgspec.msgpack.Decoder[Any]]] = {
    cls: msgspec.msgpack.Decoder(cls) for cls in _MESSAGE_TYPES
}


class DecodeError(ValueError):
    """A payload that is not a valid message.

    `reason` is one of `REASONS`; `path` is the offending field as msgspec writes it (``$.waypoints[3]``)
    when one is known, and the message names it.
    """

    def __init__(self, reason: str, message: str, path: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message
        self.path = path

    def __reduce__(self) -> tuple[type[DecodeError], tuple[str, str, str | None]]:
        return type(self), (self.reason, self.message, self.path)


def _fail(reason: str, what: str, path: str | None = None) -> DecodeError:
    return DecodeError(reason, f"{what} - at `{path}`" if path else what, path)


def _shown(text: str) -> str:
    return repr(text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS] + "...")


def encode(msg: Message) -> bytes:
    """MessagePack bytes of `msg`: a map of field names plus the ``type`` tag. Does not validate."""
    return _ENCODER.encode(msg)


def to_plain(msg: Message) -> dict[str, Any]:
    """`msg` as exactly the dict a plain-msgpack peer reads: field names, ``type`` tag, lists, bytes.

    (`msgspec.to_builtins` would keep tuples and turn bytes into base64; for JSON use `msgspec.json`.)
    """
    plain: dict[str, Any] = _PLAIN_DECODER.decode(_ENCODER.encode(msg))
    return plain


@overload
def decode(
    data: bytes | bytearray | memoryview, *, expected: None = None, max_bytes: int = MAX_PAYLOAD_BYTES
) -> Message: ...


@overload
def decode(
    data: bytes | bytearray | memoryview, *, expected: type[_M], max_bytes: int = MAX_PAYLOAD_BYTES
) -> _M: ...


def decode(
    data: bytes | bytearray | memoryview,
    *,
    expected: type[Any] | None = None,
    max_bytes: int = MAX_PAYLOAD_BYTES,
) -> Message:
    """Decode and `validate` one message (of type `expected` if given); raise DecodeError for anything else.

    Raises TypeError only for caller errors: `data` not a bytes-like object, `expected` not a message type.
    """
    decoder = _DECODER if expected is None else _TYPED_DECODERS.get(expected)
    if decoder is None:
        raise TypeError(f"expected must be one of {[c.__name__ for c in _MESSAGE_TYPES]}, got {expected!r}")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"data must be bytes-like, got {type(data).__name__}")
    size = data.nbytes if isinstance(data, memoryview) else len(data)
    if size > max_bytes:
        raise _fail("oversize", f"payload of {size} bytes exceeds the limit of {max_bytes} bytes")
    try:
        msg: Message = decoder.decode(data)
    except msgspec.ValidationError as err:
        if expected is not None:
            _raise_if_other_type(data, expected)
        raise _from_msgspec("schema", err) from None
    except msgspec.DecodeError as err:
        raise _from_msgspec("malformed", err) from None
    except (RecursionError, MemoryError, OverflowError, BufferError, ValueError) as err:
        # msgspec should never raise these for bytes input; keep the "never another exception" promise
        raise _fail("malformed", f"undecodable payload ({type(err).__name__}: {err})") from None
    validate(msg)
    return msg


def _from_msgspec(reason: str, err: msgspec.DecodeError) -> DecodeError:
    text = str(err)
    head, sep, tail = text.rpartition(" - at `")
    if sep and tail.endswith("`"):
        return _fail(reason, head, tail[:-1])
    return _fail(reason, text)


def _raise_if_other_type(data: bytes | bytearray | memoryview, expected: type[Message]) -> None:
    """Raise a "wrong_type" DecodeError if `data` is a well-formed message of a type other than `expected`."""
    try:
        other = _DECODER.decode(data)
    except (msgspec.DecodeError, RecursionError, MemoryError, OverflowError, BufferError, ValueError):
        return
    if not isinstance(other, expected):
        raise _fail("wrong_type", f"expected a {expected.__name__} message, got {type(other).__name__}")


def decode_for_key(
    key: str, data: bytes | bytearray | memoryview, *, max_bytes: int | None = None
) -> Message:
    """Decode a payload received on `key`: its type must be the key's topic's and its robot id the key's.

    `max_bytes` defaults to `MAX_MAP_PAYLOAD_BYTES` on the map key and `MAX_PAYLOAD_BYTES` elsewhere.

    Raises DecodeError: "bad_key" for a key that carries no message, "wrong_type" for another message
    type, "id_mismatch" for another robot's id, or any reason of `decode`.
    """
    if not isinstance(key, str):
        raise _fail("bad_key", f"key must be a str, got {type(key).__name__}")
    expected, key_robot_id = _key_message(key)
    if max_bytes is None:
        max_bytes = MAX_MAP_PAYLOAD_BYTES if expected is MapUpdate else MAX_PAYLOAD_BYTES
    msg = decode(data, expected=expected, max_bytes=max_bytes)
    msg_robot_id = getattr(msg, "robot_id", None)
    if key_robot_id is not None and msg_robot_id != key_robot_id:
        raise _fail(
            "id_mismatch",
            f"robot id {_shown(str(msg_robot_id))} in the message differs from the key's {key_robot_id!r}",
            "$.robot_id",
        )
    return msg


@functools.lru_cache(maxsize=4096)
def _key_message(key: str) -> tuple[type[Message], str | None]:
    """(the message type a key carries, the robot id it names): parsed once per key, as the same few
    keys per robot come in at the pose rate. Raises DecodeError "bad_key" (never cached). The cache is
    bounded: well-formed keys under made-up ids only push the least recently used ones out."""
    try:
        parsed = parse_key(key)
    except (ValueError, TypeError) as err:
        raise _fail("bad_key", str(err)) from None
    expected: type[Message] | None = None
    if parsed.kind == "robot" and isinstance(parsed.topic, RobotTopic):
        expected = TOPIC_MESSAGE[parsed.topic]
    elif parsed.kind == "edge" and isinstance(parsed.topic, EdgeTopic):
        expected = EDGE_TOPIC_MESSAGE.get(parsed.topic)
    if expected is None:
        raise _fail("bad_key", f"key {_shown(key)} carries no edgefleet message")
    return expected, parsed.robot_id


# --- validation -------------------------------------------------------------------------------------------


def validate(msg: Message) -> None:
    """Check the values msgspec's schema cannot: versions, finite floats, sizes, ids, ranges.

    Raises DecodeError naming the field; returns None for a valid message.
    """
    if msg.version not in SUPPORTED_VERSIONS:
        raise _fail(
            "bad_version",
            f"schema version {msg.version} is not supported (supported: {sorted(SUPPORTED_VERSIONS)})",
            "$.version",
        )
    match msg:
        case Pose():
            _robot_id(msg.robot_id)
            _non_negative(seq=msg.seq, stamp_ns=msg.stamp_ns)
            _finite(
                x_m=msg.x_m,
                y_m=msg.y_m,
                heading_rad=msg.heading_rad,
                speed_mps=msg.speed_mps,
                yaw_rate_radps=msg.yaw_rate_radps,
            )
        case Sightings():
            _robot_id(msg.robot_id)
            _non_negative(seq=msg.seq, stamp_ns=msg.stamp_ns, run_ns=msg.run_ns)
            _finite(origin_x_m=msg.origin_x_m, origin_y_m=msg.origin_y_m)
            _points("hits", msg.hits, MAX_SIGHTING_POINTS)
            _points("free_ends", msg.free_ends, MAX_SIGHTING_POINTS)
        case Status():
            _robot_id(msg.robot_id)
            _non_negative(seq=msg.seq, stamp_ns=msg.stamp_ns, waypoint_index=msg.waypoint_index)
            if msg.route_seq < -1:  # -1: no route yet
                raise _fail("out_of_range", f"route_seq must be >= -1, got {msg.route_seq}", "$.route_seq")
            _finite(progress_m=msg.progress_m)
            _non_negative(progress_m=msg.progress_m)
            _text("goal_id", msg.goal_id, MAX_ID_CHARS)
            _text("error", msg.error, MAX_TEXT_CHARS)
            _non_negative(
                goals_reached=msg.goals_reached,
                collisions_obstacle=msg.collisions_obstacle,
                routes_rejected=msg.routes_rejected,
                payloads_rejected=msg.payloads_rejected,
            )
            _finite(distance_m=msg.distance_m, max_lateral_dev_m=msg.max_lateral_dev_m)
            _non_negative(distance_m=msg.distance_m, max_lateral_dev_m=msg.max_lateral_dev_m)
            _at_least_minus_one(
                route_latency_ns=msg.route_latency_ns,
                clock_rtt_ns=msg.clock_rtt_ns,
                route_age_ns=msg.route_age_ns,
            )
            if abs(msg.clock_offset_ns) > MAX_CLOCK_OFFSET_NS:
                raise _fail(
                    "out_of_range",
                    f"clock_offset_ns must be within ±{MAX_CLOCK_OFFSET_NS}, got {msg.clock_offset_ns}",
                    "$.clock_offset_ns",
                )
        case Goal():
            _robot_id(msg.robot_id)
            _text("goal_id", msg.goal_id, MAX_ID_CHARS)
            _non_negative(stamp_ns=msg.stamp_ns)
            _finite(x_m=msg.x_m, y_m=msg.y_m)
            if msg.heading_rad is not None:
                _finite(heading_rad=msg.heading_rad)
        case Route():
            _robot_id(msg.robot_id)
            _non_negative(seq=msg.seq, stamp_ns=msg.stamp_ns, map_version=msg.map_version, term=msg.term)
            _points("waypoints", msg.waypoints, MAX_WAYPOINTS)
            if not 0 <= msg.released <= len(msg.waypoints):
                raise _fail(
                    "out_of_range",
                    f"released must be within [0, {len(msg.waypoints)}] (the number of waypoints), "
                    f"got {msg.released}",
                    "$.released",
                )
            _finite(lease_s=msg.lease_s)
            _non_negative(lease_s=msg.lease_s, cause_stamp_ns=msg.cause_stamp_ns)
            _text("goal_id", msg.goal_id, MAX_ID_CHARS)
        case MapUpdate():
            _validate_map_update(msg)
        case Scan():
            _validate_scan(msg)
        case WheelCommand():
            _robot_id(msg.robot_id)
            _non_negative(seq=msg.seq, stamp_ns=msg.stamp_ns, for_seq=msg.for_seq, route_term=msg.route_term)
            _finite(v_mps=msg.v_mps, w_radps=msg.w_radps)
            if msg.route_seq < -1:  # -1: no route
                raise _fail("out_of_range", f"route_seq must be >= -1, got {msg.route_seq}", "$.route_seq")
        case FleetView():
            _validate_fleet_view(msg)
        case _:
            typing.assert_never(msg)


def _validate_fleet_view(msg: FleetView) -> None:
    _non_negative(stamp_ns=msg.stamp_ns)
    if len(msg.robots) > MAX_FLEET_ROBOTS:
        raise _fail(
            "too_long", f"{len(msg.robots)} robots exceed the limit of {MAX_FLEET_ROBOTS}", "$.robots"
        )
    for i, entry in enumerate(msg.robots):
        try:
            _robot_id(entry[0])
        except DecodeError as err:
            raise _fail(err.reason, err.message.split(" - at ")[0], f"$.robots[{i}][0]") from None
        for j, value in enumerate(entry[1:], start=1):
            if not math.isfinite(value):
                raise _fail("not_finite", f"expected a finite float, got {value}", f"$.robots[{i}][{j}]")
        if entry[4] <= 0:
            raise _fail("out_of_range", f"radius_m must be > 0, got {entry[4]}", f"$.robots[{i}][4]")


def _validate_scan(msg: Scan) -> None:
    _robot_id(msg.robot_id)
    _non_negative(seq=msg.seq, stamp_ns=msg.stamp_ns)
    _finite(
        x_m=msg.x_m,
        y_m=msg.y_m,
        heading_rad=msg.heading_rad,
        angle_min_rad=msg.angle_min_rad,
        angle_step_rad=msg.angle_step_rad,
        max_range_m=msg.max_range_m,
    )
    if msg.max_range_m <= 0:
        raise _fail("out_of_range", f"max_range_m must be > 0, got {msg.max_range_m}", "$.max_range_m")
    ranges = msg.ranges_m
    if len(ranges) > MAX_SCAN_BEAMS:
        raise _fail("too_long", f"{len(ranges)} ranges exceed the limit of {MAX_SCAN_BEAMS}", "$.ranges_m")
    if all(map(math.isfinite, ranges)) and (not ranges or min(ranges) >= 0):
        return  # fast path; locate the culprit only when there is one
    for i, value in enumerate(ranges):
        if not math.isfinite(value):
            raise _fail("not_finite", f"expected a finite float, got {value}", f"$.ranges_m[{i}]")
        if value < 0:
            raise _fail("out_of_range", f"ranges must be >= 0, got {value}", f"$.ranges_m[{i}]")


def _validate_map_update(msg: MapUpdate) -> None:
    _non_negative(map_version=msg.map_version, stamp_ns=msg.stamp_ns, base_version=msg.base_version)
    _finite(origin_x_m=msg.origin_x_m, origin_y_m=msg.origin_y_m, resolution_m=msg.resolution_m)
    if msg.resolution_m <= 0:
        raise _fail("out_of_range", f"resolution_m must be > 0, got {msg.resolution_m}", "$.resolution_m")
    for name, size in (("width", msg.width), ("height", msg.height)):
        if size < 1:
            raise _fail("out_of_range", f"{name} must be >= 1, got {size}", f"$.{name}")
    n_cells = msg.width * msg.height
    if n_cells > MAX_MAP_CELLS:
        raise _fail(
            "too_long", f"map of {msg.width}x{msg.height} cells exceeds {MAX_MAP_CELLS} cells", "$.width"
        )
    if msg.full:
        if len(msg.grid) != n_cells:
            raise _fail(
                "schema",
                f"a full map of {msg.width}x{msg.height} needs {n_cells} grid bytes, got {len(msg.grid)}",
                "$.grid",
            )
        if msg.cells or msg.values:
            raise _fail("schema", "a full map carries its cells in grid, not in cells/values", "$.cells")
        if msg.grid.translate(None, _VALID_GRID_BYTES):  # bytes left over: some cell is out of range
            index, byte = next((i, b) for i, b in enumerate(msg.grid) if b not in _VALID_GRID_BYTES)
            value = byte - 256 if byte > 127 else byte  # as int8
            raise _fail(
                "out_of_range", f"occupancy must be -1 or in [0, 100], got {value}", f"$.grid[{index}]"
            )
        return
    if msg.grid:
        raise _fail("schema", "a delta map update carries cells/values, not grid", "$.grid")
    if len(msg.cells) > MAX_MAP_CELLS:
        raise _fail("too_long", f"{len(msg.cells)} cells exceed the limit of {MAX_MAP_CELLS}", "$.cells")
    if len(msg.values) != len(msg.cells):
        raise _fail(
            "schema", f"{len(msg.cells)} cells but {len(msg.values)} values: they must pair up", "$.values"
        )
    _in_range("cells", msg.cells, 0, n_cells - 1)
    _in_range("values", msg.values, _OCCUPANCY_MIN, _OCCUPANCY_MAX)


def _robot_id(robot_id: str) -> None:
    if len(robot_id) > MAX_ID_CHARS:
        raise _fail("too_long", f"robot id of {len(robot_id)} chars exceeds {MAX_ID_CHARS}", "$.robot_id")
    try:
        _validate_robot_id(robot_id)
    except ValueError as err:
        raise _fail("bad_id", str(err), "$.robot_id") from None


def _text(name: str, text: str, limit: int) -> None:
    if len(text) > limit:
        raise _fail("too_long", f"{name} of {len(text)} chars exceeds {limit}", f"$.{name}")


def _non_negative(**fields: float) -> None:
    for name, value in fields.items():
        if value < 0:
            raise _fail("out_of_range", f"{name} must be >= 0, got {value}", f"$.{name}")


def _at_least_minus_one(**fields: int) -> None:
    for name, value in fields.items():  # -1: none yet
        if value < -1:
            raise _fail("out_of_range", f"{name} must be >= -1, got {value}", f"$.{name}")


def _finite(**fields: float) -> None:
    for name, value in fields.items():
        if not math.isfinite(value):
            raise _fail("not_finite", f"expected a finite float, got {value}", f"$.{name}")


def _points(name: str, points: Sequence[tuple[float, float]], limit: int) -> None:
    if len(points) > limit:
        raise _fail("too_long", f"{len(points)} {name} exceed the limit of {limit}", f"$.{name}")
    # fast path in C; locate the culprit only when there is one
    if all(map(math.isfinite, itertools.chain.from_iterable(points))):
        return
    for i, point in enumerate(points):
        for j, value in enumerate(point):
            if not math.isfinite(value):
                raise _fail("not_finite", f"expected a finite float, got {value}", f"$.{name}[{i}][{j}]")


def _in_range(name: str, values: Sequence[int], low: int, high: int) -> None:
    if not values or (low <= min(values) and max(values) <= high):
        return
    index, value = next((i, v) for i, v in enumerate(values) if not low <= v <= high)
    raise _fail("out_of_range", f"{name} must be within [{low}, {high}], got {value}", f"$.{name}[{index}]")


__all__ = [
    "MAX_FLEET_ROBOTS",
    "MAX_ID_CHARS",
    "MAX_MAP_CELLS",
    "MAX_MAP_PAYLOAD_BYTES",
    "MAX_PAYLOAD_BYTES",
    "MAX_SCAN_BEAMS",
    "MAX_SIGHTING_POINTS",
    "MAX_TEXT_CHARS",
    "MAX_WAYPOINTS",
    "REASONS",
    "SUPPORTED_VERSIONS",
    "DecodeError",
    "decode",
    "decode_for_key",
    "encode",
    "to_plain",
    "validate",
]
