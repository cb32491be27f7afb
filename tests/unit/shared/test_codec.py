"""The strict codec: round trips, plain-msgpack interoperability, and never a crash on hostile bytes."""

from __future__ import annotations

import array
import inspect
import math
import pickle
import typing
from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from shared import codec
from shared.bounds import DEFAULT_MAX_LEASE_S, MAX_COORD_M
from shared.codec import (
    MAX_MAP_CELLS,
    MAX_MAP_PAYLOAD_BYTES,
    MAX_PAYLOAD_BYTES,
    MAX_SCAN_BEAMS,
    MAX_SIGHTING_POINTS,
    MAX_WAYPOINTS,
    REASONS,
    DecodeError,
    decode,
    decode_for_key,
    encode,
    to_plain,
)
from shared.keys import Keys, RobotTopic
from shared.messages import (
    SCHEMA_VERSION,
    FleetView,
    Goal,
    MapUpdate,
    Message,
    Pose,
    RobotMode,
    Route,
    Scan,
    Sightings,
    Status,
    WheelCommand,
)

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
PROPS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MESSAGE_TYPES: tuple[type[Message], ...] = typing.get_args(Message)
KEYS = Keys("fleet1")

# --- strategies of valid messages -------------------------------------------------------------------------

ids = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}", fullmatch=True)
finite = st.floats(allow_nan=False, allow_infinity=False)
coords = st.floats(-MAX_COORD_M, MAX_COORD_M)  # the schemas' fixed bound on coordinates
counts = st.integers(0, 2**63 - 1)
points = st.lists(st.tuples(coords, coords), max_size=12)
occupancy = st.integers(-1, 100)

poses = st.builds(
    Pose,
    robot_id=ids,
    seq=counts,
    stamp_ns=counts,
    x_m=coords,
    y_m=coords,
    heading_rad=finite,
    speed_mps=finite,
    yaw_rate_radps=finite,
)
sightings = st.builds(
    Sightings,
    robot_id=ids,
    seq=counts,
    stamp_ns=counts,
    origin_x_m=coords,
    origin_y_m=coords,
    hits=points,
    free_ends=points,
)
statuses = st.builds(
    Status,
    robot_id=ids,
    seq=counts,
    stamp_ns=counts,
    mode=st.sampled_from(typing.get_args(RobotMode)),
    route_seq=st.integers(-1, 2**63 - 1),
    waypoint_index=counts,
    progress_m=st.floats(min_value=0, allow_infinity=False),
    goal_id=st.text(max_size=64),
    error=st.text(max_size=200),
)
goals = st.builds(
    Goal,
    robot_id=ids,
    goal_id=st.text(max_size=64),
    stamp_ns=counts,
    x_m=coords,
    y_m=coords,
    heading_rad=st.none() | finite,
)
scans = st.builds(
    Scan,
    robot_id=ids,
    seq=counts,
    stamp_ns=counts,
    x_m=coords,
    y_m=coords,
    heading_rad=finite,
    ranges_m=st.lists(st.floats(min_value=0, allow_infinity=False), max_size=12),
    angle_min_rad=finite,
    angle_step_rad=finite,
    max_range_m=st.floats(min_value=1e-3, allow_infinity=False),
)
wheel_commands = st.builds(
    WheelCommand,
    robot_id=ids,
    seq=counts,
    stamp_ns=counts,
    v_mps=finite,
    w_radps=finite,
    for_seq=counts,
    mode=st.sampled_from(typing.get_args(RobotMode)),
    route_term=counts,
    route_seq=st.integers(-1, 2**63 - 1),
)


@st.composite
def routes(draw: st.DrawFn) -> Route:
    waypoints = draw(points)
    return Route(
        robot_id=draw(ids),
        seq=draw(counts),
        stamp_ns=draw(counts),
        map_version=draw(counts),
        waypoints=waypoints,
        released=draw(st.integers(0, len(waypoints))),
        lease_s=draw(st.floats(min_value=0, max_value=DEFAULT_MAX_LEASE_S)),
        goal_id=draw(st.text(max_size=64)),
        term=draw(counts),
    )


@st.composite
def map_updates(draw: st.DrawFn) -> MapUpdate:
    width, height = draw(st.integers(1, 16)), draw(st.integers(1, 16))
    common: dict[str, Any] = {
        "map_version": draw(counts),
        "stamp_ns": draw(counts),
        "origin_x_m": draw(coords),
        "origin_y_m": draw(coords),
        "resolution_m": draw(st.floats(min_value=1e-3, max_value=10)),
        "width": width,
        "height": height,
        "base_version": draw(counts),
    }
    if draw(st.booleans()):
        cells = draw(st.lists(occupancy, min_size=width * height, max_size=width * height))
        grid = bytes(v & 0xFF for v in cells)
        return MapUpdate(full=True, grid=grid, **common)
    n = draw(st.integers(0, width * height))
    return MapUpdate(
        full=False,
        cells=draw(st.lists(st.integers(0, width * height - 1), min_size=n, max_size=n)),
        values=draw(st.lists(occupancy, min_size=n, max_size=n)),
        **common,
    )


fleet_views = st.builds(
    FleetView,
    stamp_ns=counts,
    robots=st.lists(
        st.tuples(ids, coords, coords, finite, st.floats(min_value=1e-3, max_value=100.0)), max_size=8
    ),
)

messages: st.SearchStrategy[Message] = st.one_of(
    poses, sightings, statuses, goals, routes(), map_updates(), scans, wheel_commands, fleet_views
)


def tag_of(cls: type[Message]) -> str:
    tag = cls.__struct_config__.tag
    assert isinstance(tag, str)
    return tag


def plain_fields(msg: Message) -> dict[str, Any]:
    """The message as a plain dict built without the codec: lists for tuples, the tag under "type"."""
    out: dict[str, Any] = {"type": tag_of(type(msg))}
    for name in msg.__struct_fields__:
        value = getattr(msg, name)
        if isinstance(value, list):
            value = [list(v) if isinstance(v, tuple) else v for v in value]
        out[name] = value
    return out


def key_for(msg: Message) -> str:
    if isinstance(msg, MapUpdate):
        return KEYS.map()
    if isinstance(msg, FleetView):
        return KEYS.fleet_view()
    topic = {
        Pose: "pose",
        Sightings: "sightings",
        Status: "status",
        Goal: "goal",
        Route: "route",
        Scan: "scan",
        WheelCommand: "cmd",
    }[type(msg)]
    return KEYS.robot(msg.robot_id, RobotTopic(topic))


def base_messages() -> list[Message]:
    return [
        Pose("r1", 1, 10, 1.0, 2.0, 0.5, speed_mps=0.3, yaw_rate_radps=0.1),
        Sightings("r1", 2, 20, 0.0, 0.0, hits=[(1.0, 2.0), (3.0, 4.0)], free_ends=[(5.0, 6.0)]),
        Status("r1", 3, 30, "tracking", route_seq=4, waypoint_index=1, progress_m=2.5, goal_id="g1"),
        Goal("r1", "g1", 40, 5.0, 6.0, heading_rad=1.5),
        Route(
            "r1",
            5,
            50,
            7,
            waypoints=[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (2.0, 1.0)],
            released=2,
            lease_s=3.0,
        ),
        MapUpdate(1, 60, 0.0, 0.0, 0.05, 3, 2, full=True, grid=bytes([0, 100, 0xFF, 50, 0, 0])),
        MapUpdate(2, 70, 0.0, 0.0, 0.05, 3, 2, full=False, base_version=1, cells=[0, 5], values=[100, -1]),
        Scan(
            "r1",
            8,
            80,
            1.0,
            2.0,
            0.5,
            [0.5, 5.0, 1.25],
            angle_min_rad=-3.0,
            angle_step_rad=2.0,
            max_range_m=5.0,
        ),
        WheelCommand("r1", 9, 90, 0.4, -0.2, for_seq=8, mode="tracking", route_term=1, route_seq=5),
    ]


# not in base_messages (whose order other tests unpack); its checks are in tests/test_fleet_view.py too
FLEET_VIEW = FleetView(100, [("r1", 1.0, 2.0, 0.5, 0.25), ("r2", 3.0, 4.0, -0.5, 0.3)])


def reason(data: bytes, **kwargs: Any) -> str:
    with pytest.raises(DecodeError) as err:
        decode(data, **kwargs)
    assert err.value.reason in REASONS
    return err.value.reason


def replaced(msg: Message, **changes: Any) -> bytes:
    """The payload of `msg` with `changes`, built as a plain peer would (a struct refuses bad values)."""
    return bytes(msgpack.packb({**to_plain(msg), **changes}))


# --- round trips and plain msgpack ------------------------------------------------------------------------


@PROPS
@given(messages)
def test_every_message_round_trips(msg: Message) -> None:
    data = encode(msg)
    assert decode(data) == msg
    assert decode(data, expected=type(msg)) == msg
    assert decode(bytearray(data)) == msg
    assert decode(memoryview(data)) == msg
    assert decode_for_key(key_for(msg), data) == msg


@PROPS
@given(messages)
def test_plain_msgpack_reads_every_message(msg: Message) -> None:
    plain = msgpack.unpackb(encode(msg))
    assert isinstance(plain, dict)
    assert plain["type"] == tag_of(type(msg))
    assert set(plain) == {"type", *msg.__struct_fields__}
    assert plain == plain_fields(msg) == to_plain(msg)


@PROPS
@given(messages, st.data())
def test_plain_msgpack_dict_decodes_into_the_right_message(msg: Message, data: st.DataObject) -> None:
    plain = plain_fields(msg)
    # a plain peer may leave out fields whose value is the default
    defaults = dict(
        zip(msg.__struct_fields__[-len(msg.__struct_defaults__) :], msg.__struct_defaults__, strict=True)
    )
    omittable = sorted(name for name, default in defaults.items() if plain[name] == default)
    for name in data.draw(st.lists(st.sampled_from(omittable), unique=True) if omittable else st.just([])):
        del plain[name]
    # a plain peer may order the map however it likes
    items = list(plain.items())
    order = data.draw(st.permutations(range(len(items))))
    payload = msgpack.packb(dict(items[i] for i in order))
    decoded = decode(payload)
    assert type(decoded) is type(msg)
    assert decoded == msg


def test_hand_written_plain_pose() -> None:
    payload = msgpack.packb(
        {
            "type": "pose",
            "robot_id": "r7",
            "seq": 3,
            "stamp_ns": 1_000,
            "x_m": 1,
            "y_m": 2.5,
            "heading_rad": 0.0,
        }
    )
    assert decode(payload) == Pose("r7", 3, 1_000, 1.0, 2.5, 0.0)
    assert decode(payload).version == SCHEMA_VERSION


def test_base_messages_are_valid() -> None:
    for msg in base_messages():
        assert decode_for_key(key_for(msg), encode(msg)) == msg


# --- hostile input never crashes ----------------------------------------------------------------------------


def check_total(data: bytes, **kwargs: Any) -> None:
    try:
        msg = decode(data, **kwargs)
    except DecodeError as err:
        assert err.reason in REASONS
        assert str(err)
    else:
        assert isinstance(msg, MESSAGE_TYPES)


@FUZZ
@given(st.binary(max_size=512), st.sampled_from([None, *MESSAGE_TYPES]))
def test_any_bytes_give_message_or_decode_error(data: bytes, expected: type[Message] | None) -> None:
    check_total(data, expected=expected)


@FUZZ
@given(
    st.binary(max_size=256),
    st.sampled_from([*(KEYS.robot("r1", t) for t in RobotTopic), KEYS.map(), KEYS.metrics(), "junk", ""]),
)
def test_any_bytes_for_key_give_message_or_decode_error(data: bytes, key: str) -> None:
    try:
        decode_for_key(key, data)
    except DecodeError as err:
        assert err.reason in REASONS


FIELD_NAMES = sorted({name for cls in MESSAGE_TYPES for name in cls.__struct_fields__} | {"type"})
TAGS = [tag_of(cls) for cls in MESSAGE_TYPES]
leaves = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=20)
    | st.sampled_from([*TAGS, "r1", "tracking"])
)
structures = st.recursive(
    leaves,
    lambda children: (
        st.lists(children, max_size=6)
        | st.dictionaries(
            st.sampled_from(FIELD_NAMES) | st.text(max_size=8) | st.integers(-(2**63), 2**64 - 1),
            children,
            max_size=8,
        )
    ),
    max_leaves=30,
)


@st.composite
def message_shaped(draw: st.DrawFn) -> dict[Any, Any]:
    """A map with a real tag (usually) and a random subset of real field names with random values."""
    cls = draw(st.sampled_from(MESSAGE_TYPES))
    names = draw(st.lists(st.sampled_from(cls.__struct_fields__), unique=True))
    out: dict[Any, Any] = {name: draw(structures) for name in names}
    if draw(st.integers(0, 9)):
        out["type"] = tag_of(cls)
    return out


@st.composite
def nearly_valid(draw: st.DrawFn) -> dict[Any, Any]:
    """A valid message as a plain dict with one or two fields replaced by random values, or dropped."""
    plain = plain_fields(draw(messages))
    for name in draw(st.lists(st.sampled_from(sorted(plain)), min_size=1, max_size=2, unique=True)):
        if draw(st.integers(0, 4)):
            plain[name] = draw(leaves | structures)
        else:
            del plain[name]
    return plain


@FUZZ
@given(structures | message_shaped() | nearly_valid())
def test_random_msgpack_structures_give_message_or_decode_error(obj: Any) -> None:
    check_total(msgpack.packb(obj))


@FUZZ
@given(messages, st.data())
def test_mutated_messages_give_message_or_decode_error(msg: Message, data: st.DataObject) -> None:
    payload = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(payload) - 1))
        payload[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(payload)))
    check_total(bytes(payload[:cut]), expected=data.draw(st.sampled_from([None, type(msg)])))


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xc1",
        b"\x91" * 100_000,  # deep nesting
        b"\xdd\xff\xff\xff\xff",  # array header claiming 4 G elements
        b"\xdf\xff\xff\xff\xff",  # map header claiming 4 G entries
        b"\xc6\xff\xff\xff\xff",  # bin header claiming 4 GiB
        b"\xd6\xff\x00\x00\x00\x00",  # timestamp extension
        msgpack.packb([1, 2, 3]),
        msgpack.packb({"type": "pose"}) + b"\x00",  # trailing bytes
    ],
)
def test_pathological_payloads(data: bytes) -> None:
    assert reason(data) in {"malformed", "schema"}


# --- each rejection has its reason and names the field ------------------------------------------------------


def float_paths(msg: Message) -> list[tuple[str, int | None, int | None]]:
    """Every float slot of a message: (field, list index, tuple index)."""
    out: list[tuple[str, int | None, int | None]] = []
    hints = typing.get_type_hints(type(msg))
    for name in msg.__struct_fields__:
        value = getattr(msg, name)
        if isinstance(value, float) and hints[name] in (float, float | None):
            out.append((name, None, None))
        elif isinstance(value, list) and value and isinstance(value[0], tuple):
            # points are (x, y); fleet view entries (id, x, y, heading, radius)
            out.extend(
                (name, i, j)
                for i in range(len(value))
                for j, v in enumerate(value[i])
                if isinstance(v, float)
            )
        elif isinstance(value, list) and value and isinstance(value[0], float):
            out.extend((name, i, None) for i in range(len(value)))
    return out


def with_float(msg: Message, slot: tuple[str, int | None, int | None], value: float) -> bytes:
    """The payload of `msg` with `value` in `slot`, built as a plain peer would."""
    name, i, j = slot
    if i is None:
        return replaced(msg, **{name: value})
    items = [list(v) if isinstance(v, tuple) else v for v in getattr(msg, name)]
    if j is None:
        items[i] = value
    else:
        items[i][j] = value
    return replaced(msg, **{name: items})


FLOAT_SLOTS = [(msg, slot) for msg in [*base_messages(), FLEET_VIEW] for slot in float_paths(msg)]
NON_FINITE_CASES = [
    pytest.param(msg, slot, bad, id=f"{type(msg).__name__}.{slot[0]}[{slot[1]}][{slot[2]}]={bad}")
    for msg, slot in FLOAT_SLOTS
    for bad in (math.nan, math.inf, -math.inf)
]


@pytest.mark.parametrize(("msg", "slot", "bad"), NON_FINITE_CASES)
def test_non_finite_floats_rejected(
    msg: Message, slot: tuple[str, int | None, int | None], bad: float
) -> None:
    with pytest.raises(DecodeError) as err:
        decode(with_float(msg, slot, bad))
    assert err.value.reason == "not_finite"
    name, i, j = slot
    path = f"$.{name}" if i is None else f"$.{name}[{i}]" if j is None else f"$.{name}[{i}][{j}]"
    assert err.value.path == path
    assert f"`{path}`" in str(err.value)


def test_non_finite_cases_cover_every_float_field() -> None:
    covered = {(type(msg).__name__, slot[0]) for msg, slot in FLOAT_SLOTS}
    for cls in MESSAGE_TYPES:
        for name, hint in typing.get_type_hints(cls).items():
            if hint in (float, float | None, list[tuple[float, float]], list[float]):
                assert (cls.__name__, name) in covered


@PROPS
@given(messages, st.data(), st.sampled_from([math.nan, math.inf, -math.inf]))
def test_non_finite_anywhere_rejected(msg: Message, data: st.DataObject, bad: float) -> None:
    slots = float_paths(msg)
    assume(slots)
    slot = data.draw(st.sampled_from(slots))
    with pytest.raises(DecodeError) as err:
        decode(with_float(msg, slot, bad))
    assert err.value.reason == "not_finite"


def test_oversize() -> None:
    assert reason(b"\x00" * (MAX_PAYLOAD_BYTES + 1)) == "oversize"
    pose = encode(base_messages()[0])
    assert reason(pose, max_bytes=len(pose) - 1) == "oversize"
    assert decode(pose, max_bytes=len(pose)) == base_messages()[0]
    # a memoryview's size is its bytes, not its items
    assert reason(memoryview(array.array("d", [0.0, 0.0])), max_bytes=10) == "oversize"  # type: ignore[arg-type]


def test_largest_full_map_fits_the_map_key_limit() -> None:
    side = math.isqrt(MAX_MAP_CELLS)
    big = MapUpdate(1, 1, 0.0, 0.0, 0.05, side, MAX_MAP_CELLS // side, full=True, grid=bytes(MAX_MAP_CELLS))
    data = encode(big)
    assert MAX_PAYLOAD_BYTES < len(data) <= MAX_MAP_PAYLOAD_BYTES
    assert decode_for_key(KEYS.map(), data) == big
    assert reason(data) == "oversize"
    with pytest.raises(DecodeError) as err:
        decode_for_key(KEYS.map(), data, max_bytes=MAX_PAYLOAD_BYTES)
    assert err.value.reason == "oversize"


def test_unknown_tag() -> None:
    plain = plain_fields(base_messages()[0]) | {"type": "teleport"}
    with pytest.raises(DecodeError) as err:
        decode(msgpack.packb(plain))
    assert err.value.reason == "schema"
    assert "`$.type`" in str(err.value)
    missing = plain_fields(base_messages()[0])
    del missing["type"]
    assert reason(msgpack.packb(missing)) == "schema"


@pytest.mark.parametrize(
    ("field", "value", "path"),
    [
        ("seq", "abc", "$.seq"),
        ("x_m", "1.0", "$.x_m"),
        ("x_m", True, "$.x_m"),
        ("robot_id", 7, "$.robot_id"),
        ("stamp_ns", 1.5, "$.stamp_ns"),
        ("version", None, "$.version"),
    ],
)
def test_wrong_field_type_names_the_field(field: str, value: Any, path: str) -> None:
    plain = plain_fields(base_messages()[0]) | {field: value}
    with pytest.raises(DecodeError) as err:
        decode(msgpack.packb(plain))
    assert err.value.reason == "schema"
    assert err.value.path == path
    assert f"`{path}`" in str(err.value)


def test_wrong_waypoint_shape_names_the_index() -> None:
    plain = plain_fields(base_messages()[4])
    plain["waypoints"][3] = [1.0]
    with pytest.raises(DecodeError) as err:
        decode(msgpack.packb(plain))
    assert err.value.reason == "schema"
    assert "`$.waypoints[3]`" in str(err.value)


def test_unknown_and_missing_fields() -> None:
    plain = plain_fields(base_messages()[0])
    assert reason(msgpack.packb(plain | {"extra": 1})) == "schema"
    del plain["x_m"]
    with pytest.raises(DecodeError, match="x_m"):
        decode(msgpack.packb(plain))


def test_wrong_message_type() -> None:
    pose, route = base_messages()[0], base_messages()[4]
    assert reason(encode(pose), expected=Route) == "wrong_type"
    with pytest.raises(DecodeError) as err:
        decode_for_key(KEYS.pose("r1"), encode(route))
    assert err.value.reason == "wrong_type"
    assert "Pose" in str(err.value) and "Route" in str(err.value)
    with pytest.raises(DecodeError) as err:
        decode_for_key(KEYS.map(), encode(pose))
    assert err.value.reason == "wrong_type"


def test_id_mismatch() -> None:
    for msg in base_messages():
        if isinstance(msg, MapUpdate):
            continue
        key = key_for(msg).replace("/r1/", "/r2/")
        with pytest.raises(DecodeError) as err:
            decode_for_key(key, encode(msg))
        assert err.value.reason == "id_mismatch"
        assert err.value.path == "$.robot_id"


@pytest.mark.parametrize(
    "key",
    [KEYS.metrics(), KEYS.alive_robot("r1"), KEYS.alive_edge("e1"), "edgefleet/fleet1/robot/*/pose", "x", ""],
)
def test_keys_without_messages(key: str) -> None:
    with pytest.raises(DecodeError) as err:
        decode_for_key(key, encode(base_messages()[0]))
    assert err.value.reason == "bad_key"


def test_a_keys_checks_hold_on_every_message_it_carries() -> None:
    """decode_for_key parses a key once and remembers it: the second and later messages on a key
    get the same checks as the first, and a bad key stays bad."""
    pose, sightings = base_messages()[:2]
    key = key_for(pose)
    for _ in range(3):
        assert decode_for_key(key, encode(pose)) == pose
        with pytest.raises(DecodeError) as err:
            decode_for_key(key, encode(sightings))
        assert err.value.reason == "wrong_type"
        with pytest.raises(DecodeError) as err:
            decode_for_key(key.replace("/r1/", "/r2/"), encode(pose))
        assert err.value.reason == "id_mismatch"
        with pytest.raises(DecodeError) as err:
            decode_for_key("edgefleet/fleet1/robot/r1/nothing", encode(pose))
        assert err.value.reason == "bad_key"
        with pytest.raises(DecodeError) as err:
            decode_for_key(b"edgefleet/fleet1/robot/r1/pose", encode(pose))  # type: ignore[arg-type]
        assert err.value.reason == "bad_key"


def test_too_long() -> None:
    pose, sightings, status, goal, route = base_messages()[:5]
    many = [(float(i), 0.0) for i in range(MAX_WAYPOINTS + 1)]
    with pytest.raises(DecodeError) as err:
        decode(replaced(route, waypoints=many, released=0))
    assert (err.value.reason, err.value.path) == ("too_long", "$.waypoints")
    decode(replaced(route, waypoints=many[:-1], released=0))
    hits = [(1.0, 1.0)] * (MAX_SIGHTING_POINTS + 1)
    assert reason(replaced(sightings, hits=hits)) == "too_long"
    assert reason(replaced(sightings, free_ends=hits)) == "too_long"
    assert reason(replaced(goal, goal_id="g" * 65)) == "too_long"
    assert reason(replaced(status, error="e" * 1025)) == "too_long"
    assert reason(replaced(pose, robot_id="r" * 65)) == "too_long"
    scan = base_messages()[7]
    assert reason(replaced(scan, ranges_m=[1.0] * (MAX_SCAN_BEAMS + 1))) == "too_long"
    decode(replaced(scan, ranges_m=[1.0] * MAX_SCAN_BEAMS))


@pytest.mark.parametrize("version", [0, 2, 99, -1])
def test_bad_version(version: int) -> None:
    for msg in base_messages():
        with pytest.raises(DecodeError) as err:
            decode(replaced(msg, version=version))
        assert (err.value.reason, err.value.path) == ("bad_version", "$.version")


@pytest.mark.parametrize("robot_id", ["", "r 1", "a/b", "*", "$x", "-r"])
def test_bad_robot_id(robot_id: str) -> None:
    for msg in base_messages():
        if not isinstance(msg, MapUpdate):
            with pytest.raises(DecodeError) as err:
                decode(replaced(msg, robot_id=robot_id))
            assert (err.value.reason, err.value.path) == ("bad_id", "$.robot_id")


def test_out_of_range() -> None:
    pose, sightings, status, _, route, full, delta, scan, cmd = base_messages()
    cases: list[tuple[bytes, str]] = [
        (replaced(pose, seq=-1), "$.seq"),
        (replaced(sightings, run_ns=-1), "$.run_ns"),
        (replaced(pose, stamp_ns=-5), "$.stamp_ns"),
        (replaced(route, released=5), "$.released"),
        (replaced(route, released=-1), "$.released"),
        (replaced(route, lease_s=-0.5), "$.lease_s"),
        (replaced(status, route_seq=-2), "$.route_seq"),
        (replaced(status, progress_m=-1.0), "$.progress_m"),
        (replaced(full, resolution_m=0.0), "$.resolution_m"),
        (replaced(full, width=0, grid=b""), "$.width"),
        (replaced(full, grid=bytes([0, 0, 0, 0, 0, 101])), "$.grid[5]"),
        (replaced(delta, cells=[0, 6]), "$.cells[1]"),
        (replaced(delta, cells=[-1, 2]), "$.cells[0]"),
        (replaced(delta, values=[101, 0]), "$.values[0]"),
        (replaced(delta, values=[0, -2]), "$.values[1]"),
        (replaced(scan, ranges_m=[1.0, -0.5]), "$.ranges_m[1]"),
        (replaced(scan, max_range_m=0.0), "$.max_range_m"),
        (replaced(scan, seq=-1), "$.seq"),
        (replaced(cmd, for_seq=-1), "$.for_seq"),
        (replaced(cmd, route_seq=-2), "$.route_seq"),
        (replaced(cmd, route_term=-1), "$.route_term"),
    ]
    for data, path in cases:
        with pytest.raises(DecodeError) as err:
            decode(data)
        assert (err.value.reason, err.value.path) == ("out_of_range", path), path
    assert decode(replaced(route, released=4), expected=Route).released == 4
    assert decode(replaced(route, released=0), expected=Route).released == 0


def test_inconsistent_map_update() -> None:
    full, delta = base_messages()[5:7]
    assert reason(replaced(full, grid=b"\x00" * 5)) == "schema"
    assert reason(replaced(full, cells=[0], values=[0])) == "schema"
    assert reason(replaced(delta, values=[0])) == "schema"
    assert reason(replaced(delta, grid=b"\x00" * 6)) == "schema"
    assert reason(replaced(full, width=2048, height=1024, grid=b"")) == "too_long"


def test_decode_error_is_a_value_error_and_pickles() -> None:
    err = DecodeError("schema", "Expected `int`, got `str` - at `$.seq`", "$.seq")
    assert isinstance(err, ValueError)
    again = pickle.loads(pickle.dumps(err))
    assert (again.reason, again.message, again.path, str(again)) == (
        err.reason,
        err.message,
        err.path,
        str(err),
    )


def test_caller_errors_are_type_errors() -> None:
    with pytest.raises(TypeError):
        decode(encode(base_messages()[0]), expected=dict)  # type: ignore[type-var]
    with pytest.raises(TypeError):
        decode("not bytes")  # type: ignore[call-overload]


def test_huge_bad_id_is_not_echoed_whole() -> None:
    with pytest.raises(DecodeError) as err:
        decode_for_key(KEYS.pose("r1"), replaced(base_messages()[0], robot_id="r2" + "x" * 10_000))
    assert len(str(err.value)) < 300


def test_public_api_is_all() -> None:
    assert set(codec.__all__) == {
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
        "key_robot_id",
        "Bounds",
    }
    assert len(codec.__all__) == len(set(codec.__all__))
    assert all(hasattr(codec, name) for name in codec.__all__)
    defined_here = {
        name
        for name, value in vars(codec).items()
        if not name.startswith("_")
        and (inspect.isclass(value) or inspect.isfunction(value))
        and value.__module__ == codec.__name__
    }
    assert defined_here <= set(codec.__all__)
