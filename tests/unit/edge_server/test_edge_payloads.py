"""Bad payloads on every key the edge subscribes to, on the in-memory bus: random bytes, truncated and
oversized payloads, hypothesis-made messages (NaN, ±inf, huge arrays, wrong versions, ids that differ from
the key's, wrong types, unknown fields), bad ids in keys and liveliness tokens. Each is counted under the
reason the codec gives, logged once per cause, and dropped; the edge keeps serving."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared.codec import MAX_PAYLOAD_BYTES, MAX_SIGHTING_POINTS, DecodeError, decode_for_key, encode, to_plain
from shared.maps.scenario import load_scenario
from shared.messages import Goal, Pose, Route, Sightings, Status
from tests.support.harness import CROSSING, EDGE_TOPICS, KEYS, feed, reject_count, rejected, still_serving
from tests.support.memfleet import MemFleet as Fleet

HYPOTHESIS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
FAKE_IDS = ("h1", "h2")  # ids no robot of the scenario has: accepted messages change nothing that matters


@pytest.fixture
def hall() -> Iterator[Fleet]:
    fleet = Fleet(load_scenario(CROSSING), tasks=False)
    fleet.step(0.5)  # both robots present, poses in
    yield fleet
    fleet.close()


def _expect(fleet: Fleet, key: str, payload: bytes) -> str | None:
    """The reason the edge must count `payload` on `key` under (None: a valid message), decoded under the
    bounds the edge takes it with (its map, its clock)."""
    try:
        decode_for_key(key, payload, bounds=fleet.edge.bounds_for(key, fleet.now))
    except DecodeError as err:
        return err.reason
    return None


def _check_counted(fleet: Fleet, key: str, payload: bytes) -> None:
    kind = key.rsplit("/", 1)[-1]
    reason = _expect(fleet, key, payload)
    total = fleet.edge.metrics.rejected_total()
    before = reject_count(fleet, kind, reason) if reason else 0
    feed(fleet, key, payload)
    if reason is None:
        return  # a valid message: its handling may reject it for other reasons (unknown robot, off map)
    assert reject_count(fleet, kind, reason) == before + 1, (key, payload[:60], reason)
    assert fleet.edge.metrics.rejected_total() == total + 1


keys = st.sampled_from([KEYS.robot(rid, topic) for rid in ("a", *FAKE_IDS) for topic in EDGE_TOPICS])  # type: ignore[arg-type]


@HYPOTHESIS
@given(key=keys, payload=st.binary(max_size=600))
def test_random_bytes_on_every_edge_key_are_counted_by_reason(hall: Fleet, key: str, payload: bytes) -> None:
    _check_counted(hall, key, payload)


def _valid_messages() -> list[tuple[str, Any]]:
    return [
        ("pose", Pose("a", 10_000, 1, 17.0, 8.5, 0.0)),
        ("sightings", Sightings("a", 10_000, 1, 17.0, 8.5, hits=[(18.0, 8.5)], free_ends=[(17.0, 9.5)])),
        ("status", Status("a", 10_000, 1, "idle")),
        ("goal", Goal("a", "g", 1, 30.0, 9.0)),
    ]


@pytest.mark.parametrize(("topic", "msg"), _valid_messages(), ids=[t for t, _ in _valid_messages()])
def test_every_truncation_of_a_valid_message_is_rejected(hall: Fleet, topic: str, msg: Any) -> None:
    payload = encode(msg)
    key = KEYS.robot("h1", topic)  # type: ignore[arg-type]
    before = sum(rejected(hall).get(topic, {}).values())
    for n in range(len(payload)):
        _check_counted(hall, key, payload[:n])
    assert sum(rejected(hall).get(topic, {}).values()) == before + len(payload)
    assert set(rejected(hall)[topic]) <= {"malformed", "schema"}


def test_oversized_payloads_are_rejected_before_decoding(hall: Fleet) -> None:
    for topic in EDGE_TOPICS:
        feed(hall, KEYS.robot("a", topic), b"\x00" * (MAX_PAYLOAD_BYTES + 1))  # type: ignore[arg-type]
        assert reject_count(hall, topic, "oversize") == 1
    still_serving(hall)


finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e4, max_value=1e4)
any_float = st.floats(allow_nan=True, allow_infinity=True) | finite
big_int = st.integers(min_value=-(2**63), max_value=2**63 - 1)
ids = st.sampled_from([*FAKE_IDS, "a", "b", "bad id", "", "x" * 65, "-lead"])
points = st.lists(st.tuples(any_float, any_float), max_size=8) | st.builds(
    lambda n: [(1.0, 1.0)] * n, st.integers(MAX_SIGHTING_POINTS - 2, MAX_SIGHTING_POINTS + 50)
)
versions = st.sampled_from([1, 1, 1, 0, 2, -1, 2**40])

messages = st.one_of(
    st.builds(Pose, ids, big_int, big_int, any_float, any_float, any_float, any_float, any_float, versions),
    st.builds(
        Sightings,
        ids,
        big_int,
        big_int,
        any_float,
        any_float,
        hits=points,
        free_ends=points,
        version=versions,
    ),
    st.builds(
        Status,
        ids,
        big_int,
        big_int,
        st.sampled_from(["idle", "tracking", "holding"]),
        route_seq=big_int,
        progress_m=any_float,
        goal_id=st.text(max_size=80),
        error=st.text(max_size=40) | st.just("e" * 2000),
        version=versions,
        clock_offset_ns=big_int,
    ),
    st.builds(
        Goal, ids, st.text(max_size=80), big_int, any_float, any_float, any_float | st.none(), versions
    ),
)


@HYPOTHESIS
@given(msg=messages, key_id=st.sampled_from(FAKE_IDS), on_own_key=st.booleans())
def test_hypothesis_messages_are_counted_by_reason(
    hall: Fleet, msg: Pose | Sightings | Status | Goal, key_id: str, on_own_key: bool
) -> None:
    topic = {Pose: "pose", Sightings: "sightings", Status: "status", Goal: "goal"}[type(msg)]
    robot_id = msg.robot_id if on_own_key and msg.robot_id in FAKE_IDS else key_id
    _check_counted(hall, KEYS.robot(robot_id, topic), encode(msg))  # type: ignore[arg-type]


plain_values = st.one_of(
    st.none(),
    st.booleans(),
    big_int,
    any_float,
    st.text(max_size=10),
    st.binary(max_size=10),
    st.just([1, 2]),
)


@HYPOTHESIS
@given(
    base=st.sampled_from([m for _, m in _valid_messages()]),
    field=st.sampled_from(
        ["robot_id", "seq", "stamp_ns", "x_m", "hits", "mode", "goal_id", "type", "version"]
    ),
    value=plain_values,
    extra=st.dictionaries(st.text(min_size=1, max_size=8), plain_values, max_size=2),
)
def test_plain_msgpack_dicts_with_wrong_types_or_unknown_fields(
    hall: Fleet, base: Any, field: str, value: Any, extra: dict[str, Any]
) -> None:
    """A plain-msgpack peer's dicts: a field set to a value of any type, unknown fields added."""
    plain = to_plain(base)
    plain = {**plain, "robot_id": "h1", field: value, **{f"zz_{k}": v for k, v in extra.items()}}
    topic = {"pose": "pose", "sightings": "sightings", "status": "status", "goal": "goal"}[
        to_plain(base)["type"]
    ]
    _check_counted(hall, KEYS.robot("h1", topic), msgspec.msgpack.encode(plain))  # type: ignore[arg-type]


def test_each_reason_is_counted_logged_once_and_the_edge_keeps_serving(
    hall: Fleet, caplog: pytest.LogCaptureFixture
) -> None:
    """A fixed set of bad inputs, one per reason, each sent twice: the reject table is exactly as
    expected, each cause is logged once, and afterwards a pose and a goal are still served."""
    nan, inf = math.nan, math.inf
    t = hall.now  # stamps on the edge's clock
    pose = Pose("a", 10**9, t, 17.0, 8.5, 0.0)
    cases: list[tuple[str, bytes]] = [
        (KEYS.pose("a"), b"\xc1 not msgpack"),  # malformed
        (KEYS.pose("a"), b"\x00" * (MAX_PAYLOAD_BYTES + 1)),  # oversize
        (KEYS.pose("a"), msgspec.msgpack.encode({**to_plain(pose), "robot_id": 7})),  # schema: wrong type
        (
            KEYS.status("a"),
            msgspec.msgpack.encode({**to_plain(Status("a", 1, t, "idle")), "evil": 1}),
        ),  # schema
        (KEYS.pose("a"), encode(Route("a", 1, t, 0, [(1.0, 1.0)], 1, 3.0))),  # wrong_type
        (KEYS.pose("a"), encode(Pose("a", 5, t, 1.0, 1.0, 0.0, version=2))),  # bad_version
        (KEYS.pose("a"), encode(Pose("a", 5, t, nan, 1.0, 0.0))),  # not_finite
        (KEYS.sightings("a"), encode(Sightings("a", 5, t, 1.0, 1.0, hits=[(inf, 1.0)]))),  # not_finite
        (KEYS.sightings("a"), encode(Sightings("a", 5, t, 1.0, 1.0, hits=[(1.0, 1.0)] * 5000))),  # too_long
        (KEYS.goal("a"), encode(Goal("b", "g", t, 30.0, 9.0))),  # id_mismatch
        (KEYS.goal("a"), encode(Goal("bad id", "g", t, 30.0, 9.0))),  # bad_id
        (KEYS.status("a"), encode(Status("a", -3, t, "idle"))),  # out_of_range
        ("edgefleet/demo/robot/bad!id/pose", encode(Pose("a", 5, t, 1.0, 1.0, 0.0))),  # bad_key
        (KEYS.goal("a"), encode(Goal("a", "far", t, 45.0, -3.0))),  # off_map (the edge's check)
        (KEYS.goal("a"), encode(Goal("a", "farther", t, 500.0, -3.0))),  # out_of_range (beyond the margin)
        (KEYS.pose("a"), encode(Pose("a", 5, t - 700 * 10**9, 1.0, 1.0, 0.0))),  # bad_stamp: 700 s old
        (KEYS.goal("h1"), encode(Goal("h1", "g", t, 30.0, 9.0))),  # unknown_robot (the edge's check)
    ]
    caplog.set_level(logging.WARNING, logger="edge_server.metrics")
    for key, payload in cases * 2:
        feed(hall, key, payload)
    token = hall.probe.declare_token("edgefleet/demo/alive/robot/bad!id")  # a liveliness key with a bad id
    token.close()
    hall.edge.step()
    expected = {
        "pose": {
            "malformed": 2,
            "oversize": 2,
            "schema": 2,
            "wrong_type": 2,
            "bad_version": 2,
            "not_finite": 2,
            "bad_key": 2,
            "bad_stamp": 2,
        },
        "status": {"schema": 2, "out_of_range": 2},
        "sightings": {"not_finite": 2, "too_long": 2},
        "goal": {"id_mismatch": 2, "bad_id": 2, "off_map": 2, "out_of_range": 2, "unknown_robot": 2},
        "alive": {"bad_key": 2},  # the token's appearance and its disappearance
    }
    assert rejected(hall) == expected
    warnings = [r.getMessage() for r in caplog.records if r.getMessage().startswith("rejected a ")]
    assert len(warnings) == sum(len(v) for v in expected.values()), warnings  # once per (kind, reason)
    assert any("not_finite" in w and "x_m" in w for w in warnings)  # the log names the field
    assert hall.edge.plans["a"].goal is None or hall.edge.plans["a"].goal.goal_id != "far"
    still_serving(hall)
