"""Key expressions: the layout of docs/design.md, build/parse round trips, invalid names refused."""

from __future__ import annotations

import inspect
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared import keys
from shared.keys import (
    EDGE_TOPIC_MESSAGE,
    TOPIC_MESSAGE,
    EdgeTopic,
    Keys,
    ParsedKey,
    RobotTopic,
    parse_key,
    validate_edge_id,
    validate_fleet,
    validate_robot_id,
)
from shared.messages import FleetView, Goal, MapUpdate, Pose, Route, Scan, Sightings, Status, WheelCommand

NAMES = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}", fullmatch=True)
INVALID_NAMES = [
    "",
    "a/b",
    "*",
    "**",
    "r 1",
    "x" * 65,
    "$x",
    "$*",
    "r#1",
    "r?",
    "r@1",
    "-r1",
    "_r1",
    "r1\n",  # a trailing newline slips through `re.match(...$)`; fullmatch must reject it
    "\u00e9",
    "r1/",
]


def test_keys_match_design_layout() -> None:
    k = Keys("warehouse-1")
    assert k.prefix == "edgefleet/warehouse-1"
    assert k.pose("r1") == "edgefleet/warehouse-1/robot/r1/pose"
    assert k.sightings("r1") == "edgefleet/warehouse-1/robot/r1/sightings"
    assert k.status("r1") == "edgefleet/warehouse-1/robot/r1/status"
    assert k.goal("r1") == "edgefleet/warehouse-1/robot/r1/goal"
    assert k.route("r1") == "edgefleet/warehouse-1/robot/r1/route"
    assert k.scan("r1") == "edgefleet/warehouse-1/robot/r1/scan"
    assert k.cmd("r1") == "edgefleet/warehouse-1/robot/r1/cmd"
    assert k.map() == "edgefleet/warehouse-1/edge/map"
    assert k.metrics() == "edgefleet/warehouse-1/edge/metrics"
    assert k.alive_robot("r1") == "edgefleet/warehouse-1/alive/robot/r1"
    assert k.alive_edge("edge0") == "edgefleet/warehouse-1/alive/edge/edge0"
    assert k.all_robots(RobotTopic.POSE) == "edgefleet/warehouse-1/robot/*/pose"
    assert k.alive_robots() == "edgefleet/warehouse-1/alive/robot/*"
    assert k.alive_edges() == "edgefleet/warehouse-1/alive/edge/*"


@pytest.mark.parametrize("topic", list(RobotTopic))
def test_robot_key_round_trip_every_topic(topic: RobotTopic) -> None:
    k = Keys("f")
    key = k.robot("robot_7", topic)
    assert key == getattr(k, topic.value)("robot_7")
    assert parse_key(key) == ParsedKey(fleet="f", kind="robot", robot_id="robot_7", topic=topic)
    assert key.replace("robot_7", "*") == k.all_robots(topic)


@pytest.mark.parametrize("topic", list(EdgeTopic))
def test_edge_key_round_trip(topic: EdgeTopic) -> None:
    k = Keys("f")
    builder = {EdgeTopic.FLEET: "fleet_view"}.get(topic, topic.value)  # `fleet` is the fleet name field
    key = getattr(k, builder)()
    assert key == f"edgefleet/f/edge/{topic.value}"
    assert parse_key(key) == ParsedKey(fleet="f", kind="edge", topic=topic)


def test_alive_keys_round_trip() -> None:
    k = Keys("f")
    assert parse_key(k.alive_robot("r-2")) == ParsedKey(fleet="f", kind="alive_robot", robot_id="r-2")
    assert parse_key(k.alive_edge("e1")) == ParsedKey(fleet="f", kind="alive_edge", edge_id="e1")


@settings(max_examples=200, deadline=None)
@given(fleet=NAMES, robot_id=NAMES, topic=st.sampled_from(list(RobotTopic)))
def test_any_valid_names_round_trip(fleet: str, robot_id: str, topic: RobotTopic) -> None:
    k = Keys(fleet)
    parsed = parse_key(k.robot(robot_id, topic))
    assert (parsed.fleet, parsed.kind, parsed.robot_id, parsed.topic) == (fleet, "robot", robot_id, topic)
    assert parse_key(k.alive_robot(robot_id)).robot_id == robot_id
    assert parse_key(k.alive_edge(robot_id)).edge_id == robot_id


@pytest.mark.parametrize("bad", INVALID_NAMES)
def test_invalid_names_rejected_everywhere(bad: str) -> None:
    for validate in (validate_robot_id, validate_fleet, validate_edge_id):
        with pytest.raises(ValueError, match="invalid"):
            validate(bad)
    with pytest.raises(ValueError):
        Keys(bad)
    k = Keys("f")
    for build in (k.pose, k.sightings, k.status, k.goal, k.route, k.alive_robot, k.alive_edge):
        with pytest.raises(ValueError):
            build(bad)
    with pytest.raises(ValueError, match="not an edgefleet key"):
        parse_key(f"edgefleet/f/robot/{bad}/pose")
    with pytest.raises(ValueError, match="not an edgefleet key"):
        parse_key(f"edgefleet/{bad}/edge/map")


def test_name_limits() -> None:
    assert validate_robot_id("a" * 64) == "a" * 64
    assert validate_robot_id("0") == "0"
    assert validate_robot_id("R_2-b") == "R_2-b"
    with pytest.raises(ValueError, match="65 chars"):
        validate_robot_id("a" * 65)
    with pytest.raises(ValueError) as err:
        validate_robot_id("x" * 10_000)
    assert len(str(err.value)) < 300, "a huge invalid id must not be echoed whole"


def test_non_str_names_are_type_errors() -> None:
    with pytest.raises(TypeError):
        validate_robot_id(7)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        parse_key(b"edgefleet/f/edge/map")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "key",
    [
        "",
        "edgefleet",
        "edgefleet/f",
        "edgefleet/f/edge",
        "edgefleet/f/edge/map/",
        "edgefleet/f/edge/maps",
        "edgefleet/f/edge/*",
        "edgefleet/f/robot/*/pose",
        "edgefleet/f/robot/**",
        "edgefleet/f/robot/r1",
        "edgefleet/f/robot/r1/pose/extra",
        "edgefleet/f/robot/r1/teleport",
        "edgefleet/f/robot/r1/POSE",
        "edgefleet//robot/r1/pose",
        "edgefleet/*/robot/r1/pose",
        "/edgefleet/f/robot/r1/pose",
        "other/f/robot/r1/pose",
        "Edgefleet/f/robot/r1/pose",
        "edgefleet/f/alive/robot",
        "edgefleet/f/alive/robot/*",
        "edgefleet/f/alive/cat/c1",
        "edgefleet/f/alive/robot/r1/x",
    ],
)
def test_parse_key_rejects_non_keys(key: str) -> None:
    with pytest.raises(ValueError, match="not an edgefleet key"):
        parse_key(key)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from("edgfltrobpsuamv/*$#?_- 1"), max_size=40) | st.text(max_size=40))
def test_parse_key_any_text_gives_key_or_value_error(text: str) -> None:
    try:
        parsed = parse_key(text)
    except ValueError:
        return
    assert text.startswith(f"edgefleet/{parsed.fleet}/")
    assert "*" not in text


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=70))
def test_validate_accepts_exactly_the_name_rule(text: str) -> None:
    expected = re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}", text, flags=re.ASCII) is not None
    try:
        validate_robot_id(text)
    except ValueError:
        assert not expected
    else:
        assert expected


def test_topic_message_types() -> None:
    assert dict(TOPIC_MESSAGE) == {
        RobotTopic.POSE: Pose,
        RobotTopic.SIGHTINGS: Sightings,
        RobotTopic.STATUS: Status,
        RobotTopic.GOAL: Goal,
        RobotTopic.ROUTE: Route,
        RobotTopic.SCAN: Scan,
        RobotTopic.CMD: WheelCommand,
    }
    assert dict(EDGE_TOPIC_MESSAGE) == {EdgeTopic.MAP: MapUpdate, EdgeTopic.FLEET: FleetView}
    with pytest.raises(TypeError):
        TOPIC_MESSAGE[RobotTopic.POSE] = Route  # type: ignore[index]


def test_keys_is_frozen() -> None:
    k = Keys("f")
    with pytest.raises(AttributeError):
        k.fleet = "g"  # type: ignore[misc]


def test_public_api_is_all() -> None:
    assert set(keys.__all__) == {
        "EDGE_TOPIC_MESSAGE",
        "MAX_NAME_CHARS",
        "ROOT",
        "TOPIC_MESSAGE",
        "EdgeTopic",
        "KeyKind",
        "Keys",
        "ParsedKey",
        "RobotTopic",
        "parse_key",
        "validate_edge_id",
        "validate_fleet",
        "validate_robot_id",
    }
    assert len(keys.__all__) == len(set(keys.__all__))
    assert all(hasattr(keys, name) for name in keys.__all__)
    defined_here = {
        name
        for name, value in vars(keys).items()
        if not name.startswith("_")
        and (inspect.isclass(value) or inspect.isfunction(value))
        and value.__module__ == keys.__name__
    }
    assert defined_here <= set(keys.__all__)
