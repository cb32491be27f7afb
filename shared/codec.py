"""Strict MessagePack codec for every edgefleet message: decode against the schema, then check the values.

The edge never trusts a payload (docs/design.md): any bytes given to `decode` yield a valid message or a
`DecodeError` whose `reason` is a short stable category for counting and logging once per cause; no other
exception escapes. Messages are MessagePack maps keyed by field name with a ``type`` tag, so a peer using
only the plain `msgpack` package can read and write them.
"""

from __future__ import annotations

import functools
import math
import re
import typing
from typing import Any, Final, TypeVar, overload

import msgspec

from shared.bounds import (
    MAX_FLEET_ROBOTS,
    MAX_ID_CHARS,
    MAX_MAP_CELLS,
    MAX_SCAN_BEAMS,
    MAX_SIGHTING_POINTS,
    MAX_TEXT_CHARS,
    MAX_WAYPOINTS,
    Bounds,
    BoundsError,
    bounds_in_force,
)
from shared.keys import EDGE_TOPIC_MESSAGE, TOPIC_MESSAGE, EdgeTopic, RobotTopic, parse_key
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
        "bad_stamp",  # a stamp too far from the receiver's clock (shared.bounds.Bounds)
    }
)
"""Every value `DecodeError.reason` takes."""

_M = TypeVar("_M", Pose, Sightings, Status, Goal, Route, MapUpdate, Scan, WheelCommand, FleetView)

_SHOWN_CHARS: Final = 40
# msgspec's words for a broken constraint: "Expected `float` >= 0.0", "Expected `array` of length <= 3"
_CONSTRAINT_RE: Final = re.compile(r"Expected `(\w+)` (of length )?(<=|>=|<|>|matching regex) ?(.*)")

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
    data: bytes | bytearray | memoryview,
    *,
    expected: None = None,
    max_bytes: int = MAX_PAYLOAD_BYTES,
    bounds: Bounds | None = None,
) -> Message: ...


@overload
def decode(
    data: bytes | bytearray | memoryview,
    *,
    expected: type[_M],
    max_bytes: int = MAX_PAYLOAD_BYTES,
    bounds: Bounds | None = None,
) -> _M: ...


def decode(
    data: bytes | bytearray | memoryview,
    *,
    expected: type[Any] | None = None,
    max_bytes: int = MAX_PAYLOAD_BYTES,
    bounds: Bounds | None = None,
) -> Message:
    """Decode one message (of type `expected` if given) against its schema, the schema's limits and the
    receiver's `bounds` (None: the defaults, `shared.bounds`); raise DecodeError for anything else.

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
        if bounds is None:
            msg: Message = decoder.decode(data)
        else:
            with bounds_in_force(bounds):
                msg = decoder.decode(data)
    except msgspec.ValidationError as err:
        if expected is not None:  # which type it is does not depend on the receiver's bounds
            _raise_if_other_type(data, expected)
        raise _from_validation(err, data) from None
    except msgspec.DecodeError as err:
        raise _from_msgspec("malformed", err) from None
    except (RecursionError, MemoryError, OverflowError, BufferError, ValueError) as err:
        # msgspec should never raise these for bytes input; keep the "never another exception" promise
        raise _fail("malformed", f"undecodable payload ({type(err).__name__}: {err})") from None
    return msg


def _split(err: msgspec.DecodeError) -> tuple[str, str | None]:
    """(msgspec's message, the path it names or None)."""
    text = str(err)
    head, sep, tail = text.rpartition(" - at `")
    if sep and tail.endswith("`"):
        return head, tail[:-1]
    return text, None


def _from_msgspec(reason: str, err: msgspec.DecodeError) -> DecodeError:
    head, path = _split(err)
    return _fail(reason, head, path)


def _from_validation(err: msgspec.ValidationError, data: bytes | bytearray | memoryview) -> DecodeError:
    """The reason behind a schema error: a receiver bound or cross-field rule (`BoundsError` from a
    `__post_init__`), a broken `Meta` constraint (a number out of range or not finite, a list or string
    too long, a robot id that is not a name, another schema version), or the schema itself."""
    head, path = _split(err)
    cause = err.__cause__
    if isinstance(cause, BoundsError):
        return _fail(cause.reason, cause.message, f"{path or '$'}.{cause.field}")
    match = _CONSTRAINT_RE.match(head)
    if match is None or path is None:
        return _fail("schema", head, path)
    kind, length, _op, _limit = match.groups()
    if path.endswith(".version"):
        value = _value_at(data, path)
        return _fail(
            "bad_version",
            f"schema version {value} is not supported (supported: {sorted(SUPPORTED_VERSIONS)})",
            path,
        )
    if length:
        return _fail("too_long", head, path)
    if kind == "str":  # a pattern: robot ids
        try:
            _validate_robot_id(str(_value_at(data, path)))
        except ValueError as bad:
            return _fail("bad_id", str(bad), path)
        return _fail("bad_id", head, path)
    value = _value_at(data, path)
    if isinstance(value, float) and not math.isfinite(value):
        return _fail("not_finite", f"expected a finite float, got {value}", path)
    return _fail("out_of_range", f"{head}, got {value}", path)


_PATH_PART_RE: Final = re.compile(r"\.(\w+)|\[(\d+)\]")


def _value_at(data: bytes | bytearray | memoryview, path: str) -> Any:
    """The plain value at msgspec's `path` (``$.hits[3][0]``) in `data`, None where there is none (only
    on the error path: a second, plain decode)."""
    try:
        value: Any = _PLAIN_DECODER.decode(data)
    except (msgspec.DecodeError, RecursionError, MemoryError, OverflowError, BufferError, ValueError):
        return None
    for name, index in _PATH_PART_RE.findall(path):
        try:
            value = value[name] if name else value[int(index)]
        except (KeyError, IndexError, TypeError):
            return None
    return value


def _raise_if_other_type(data: bytes | bytearray | memoryview, expected: type[Message]) -> None:
    """Raise a "wrong_type" DecodeError if `data` is a well-formed message of a type other than `expected`."""
    try:
        other = _DECODER.decode(data)
    except (msgspec.DecodeError, RecursionError, MemoryError, OverflowError, BufferError, ValueError):
        return
    if not isinstance(other, expected):
        raise _fail("wrong_type", f"expected a {expected.__name__} message, got {type(other).__name__}")


def decode_for_key(
    key: str,
    data: bytes | bytearray | memoryview,
    *,
    max_bytes: int | None = None,
    bounds: Bounds | None = None,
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
    msg = decode(data, expected=expected, max_bytes=max_bytes, bounds=bounds)
    msg_robot_id = getattr(msg, "robot_id", None)
    if key_robot_id is not None and msg_robot_id != key_robot_id:
        raise _fail(
            "id_mismatch",
            f"robot id {_shown(str(msg_robot_id))} in the message differs from the key's {key_robot_id!r}",
            "$.robot_id",
        )
    return msg


def key_robot_id(key: str) -> str | None:
    """The robot id a message key names (None for an edge key); raises DecodeError "bad_key"."""
    if not isinstance(key, str):
        raise _fail("bad_key", f"key must be a str, got {type(key).__name__}")
    return _key_message(key)[1]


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
    "Bounds",
    "DecodeError",
    "decode",
    "decode_for_key",
    "encode",
    "key_robot_id",
    "to_plain",
]
