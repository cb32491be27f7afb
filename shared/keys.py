"""Zenoh key expressions of one fleet, built and parsed in this one place (docs/design.md, "Key expressions").

Every key lives under ``edgefleet/<fleet>/``; robot keys carry the robot id as their own path segment so
a router's access control can confine each robot to its own prefix. Names (fleet, robot and edge ids) are
1-64 characters of ``[A-Za-z0-9_-]`` starting with a letter or digit, so no name can smuggle a Zenoh
wildcard (``*``, ``$*``), a separator (``/``) or a verbatim chunk (``@``) into a key.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import Final, Literal

from shared.messages import (
    NAME_PATTERN,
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

ROOT: Final = "edgefleet"
MAX_NAME_CHARS: Final = 64

_NAME_RE: Final = re.compile(NAME_PATTERN)  # the schemas' robot ids: one pattern
_SHOWN_CHARS: Final = 80  # an invalid name is echoed in errors only up to this many characters

KeyKind = Literal["robot", "edge", "alive_robot", "alive_edge"]


class RobotTopic(StrEnum):
    """The last segment of a per-robot key: ``edgefleet/<fleet>/robot/<id>/<topic>``."""

    POSE = "pose"
    SIGHTINGS = "sightings"
    STATUS = "status"
    GOAL = "goal"
    ROUTE = "route"
    SCAN = "scan"  # central control mode: raw scans, robot → edge
    CMD = "cmd"  # central control mode: wheel commands, edge → robot


class EdgeTopic(StrEnum):
    """The last segment of an edge key: ``edgefleet/<fleet>/edge/<topic>``."""

    MAP = "map"
    METRICS = "metrics"
    CLOCK = "clock"
    FLEET = "fleet"  # the fleet's positions, for robots that may not read each other's poses


TOPIC_MESSAGE: Final[Mapping[RobotTopic, type[Message]]] = MappingProxyType(
    {
        RobotTopic.POSE: Pose,
        RobotTopic.SIGHTINGS: Sightings,
        RobotTopic.STATUS: Status,
        RobotTopic.GOAL: Goal,
        RobotTopic.ROUTE: Route,
        RobotTopic.SCAN: Scan,
        RobotTopic.CMD: WheelCommand,
    }
)
"""The message type each per-robot topic carries."""

EDGE_TOPIC_MESSAGE: Final[Mapping[EdgeTopic, type[Message]]] = MappingProxyType(
    {EdgeTopic.MAP: MapUpdate, EdgeTopic.FLEET: FleetView}
)
"""The message type each edge topic carries; ``metrics`` and ``clock`` are queryables with no schema here."""


def _validate_name(name: object, what: str) -> str:
    if not isinstance(name, str):
        raise TypeError(f"{what} must be a str, got {type(name).__name__}")
    if _NAME_RE.fullmatch(name) is None:
        shown = name if len(name) <= _SHOWN_CHARS else name[:_SHOWN_CHARS] + "..."
        raise ValueError(
            f"invalid {what} {shown!r} ({len(name)} chars): must be 1-{MAX_NAME_CHARS} characters of "
            "[A-Za-z0-9_-] starting with a letter or digit"
        )
    return name


def validate_robot_id(robot_id: str) -> str:
    """Return `robot_id` unchanged if it is a valid robot id; raise ValueError naming the problem."""
    return _validate_name(robot_id, "robot id")


def validate_fleet(fleet: str) -> str:
    """Return `fleet` unchanged if it is a valid fleet name; raise ValueError naming the problem."""
    return _validate_name(fleet, "fleet name")


def validate_edge_id(edge_id: str) -> str:
    """Return `edge_id` unchanged if it is a valid edge id; raise ValueError naming the problem."""
    return _validate_name(edge_id, "edge id")


@dataclass(frozen=True)
class Keys:
    """Builds every key expression of one fleet; the fleet name is validated on construction."""

    fleet: str

    def __post_init__(self) -> None:
        validate_fleet(self.fleet)

    @property
    def prefix(self) -> str:
        """``edgefleet/<fleet>``: the namespace every key of this fleet lives in."""
        return f"{ROOT}/{self.fleet}"

    def robot(self, robot_id: str, topic: RobotTopic) -> str:
        """``edgefleet/<fleet>/robot/<robot_id>/<topic>``."""
        return f"{self.prefix}/robot/{validate_robot_id(robot_id)}/{RobotTopic(topic)}"

    def pose(self, robot_id: str) -> str:
        """The key a robot publishes its pose on."""
        return self.robot(robot_id, RobotTopic.POSE)

    def sightings(self, robot_id: str) -> str:
        """The key a robot publishes its range-sensor sightings on."""
        return self.robot(robot_id, RobotTopic.SIGHTINGS)

    def status(self, robot_id: str) -> str:
        """The key a robot publishes its status on."""
        return self.robot(robot_id, RobotTopic.STATUS)

    def goal(self, robot_id: str) -> str:
        """The key a client publishes a navigation goal for `robot_id` on."""
        return self.robot(robot_id, RobotTopic.GOAL)

    def route(self, robot_id: str) -> str:
        """The key the edge publishes `robot_id`'s route on."""
        return self.robot(robot_id, RobotTopic.ROUTE)

    def scan(self, robot_id: str) -> str:
        """The key a robot in central control mode publishes its raw range scans on."""
        return self.robot(robot_id, RobotTopic.SCAN)

    def cmd(self, robot_id: str) -> str:
        """The key the central controller publishes `robot_id`'s wheel commands on."""
        return self.robot(robot_id, RobotTopic.CMD)

    def all_robots(self, topic: RobotTopic) -> str:
        """``edgefleet/<fleet>/robot/*/<topic>``: one topic of every robot (for the edge's subscribers)."""
        return f"{self.prefix}/robot/*/{RobotTopic(topic)}"

    def map(self) -> str:
        """``edgefleet/<fleet>/edge/map``: the fused map's versions and deltas."""
        return f"{self.prefix}/edge/{EdgeTopic.MAP}"

    def metrics(self) -> str:
        """``edgefleet/<fleet>/edge/metrics``: the edge's traffic and latency queryable."""
        return f"{self.prefix}/edge/{EdgeTopic.METRICS}"

    def clock(self) -> str:
        """``edgefleet/<fleet>/edge/clock``: the edge's clock queryable (NTP-style pings, shared.clock)."""
        return f"{self.prefix}/edge/{EdgeTopic.CLOCK}"

    def fleet_view(self) -> str:
        """``edgefleet/<fleet>/edge/fleet``: the fleet's positions as the edge knows them (FleetView).

        (Not ``fleet()``: that name is the fleet name field.)"""
        return f"{self.prefix}/edge/{EdgeTopic.FLEET}"

    def alive_robot(self, robot_id: str) -> str:
        """``edgefleet/<fleet>/alive/robot/<robot_id>``: a robot's liveliness token."""
        return f"{self.prefix}/alive/robot/{validate_robot_id(robot_id)}"

    def alive_robots(self) -> str:
        """``edgefleet/<fleet>/alive/robot/*``: every robot's liveliness token."""
        return f"{self.prefix}/alive/robot/*"

    def alive_edge(self, edge_id: str) -> str:
        """``edgefleet/<fleet>/alive/edge/<edge_id>``: an edge server's liveliness token."""
        return f"{self.prefix}/alive/edge/{validate_edge_id(edge_id)}"

    def alive_edges(self) -> str:
        """``edgefleet/<fleet>/alive/edge/*``: every edge server's liveliness token."""
        return f"{self.prefix}/alive/edge/*"


@dataclass(frozen=True)
class ParsedKey:
    """A concrete key taken apart; exactly one of `robot_id` / `edge_id` is set for robot and alive keys.

    `topic` is a RobotTopic for ``robot`` keys, an EdgeTopic for ``edge`` keys and None for liveliness keys.
    """

    fleet: str
    kind: KeyKind
    robot_id: str | None = None
    edge_id: str | None = None
    topic: RobotTopic | EdgeTopic | None = None


_ROBOT_TOPICS: Final = frozenset(t.value for t in RobotTopic)
_EDGE_TOPICS: Final = frozenset(t.value for t in EdgeTopic)


def _invalid(key: str, why: str) -> ValueError:
    shown = key if len(key) <= 2 * _SHOWN_CHARS else key[: 2 * _SHOWN_CHARS] + "..."
    return ValueError(f"not an edgefleet key ({why}): {shown!r}")


def _name_in_key(key: str, name: str, what: str) -> str:
    try:
        return _validate_name(name, what)
    except ValueError as err:
        raise _invalid(key, str(err)) from None


def parse_key(key: str) -> ParsedKey:
    """Take a concrete (wildcard-free) key apart; raise ValueError for anything that is not one of ours."""
    if not isinstance(key, str):
        raise TypeError(f"key must be a str, got {type(key).__name__}")
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != ROOT:
        raise _invalid(key, f"expected {ROOT}/<fleet>/...")
    fleet = _name_in_key(key, parts[1], "fleet name")
    match parts[2:]:
        case ["robot", robot_id, topic] if topic in _ROBOT_TOPICS:
            robot_id = _name_in_key(key, robot_id, "robot id")
            return ParsedKey(fleet, "robot", robot_id=robot_id, topic=RobotTopic(topic))
        case ["edge", topic] if topic in _EDGE_TOPICS:
            return ParsedKey(fleet, "edge", topic=EdgeTopic(topic))
        case ["alive", "robot", robot_id]:
            return ParsedKey(fleet, "alive_robot", robot_id=_name_in_key(key, robot_id, "robot id"))
        case ["alive", "edge", edge_id]:
            return ParsedKey(fleet, "alive_edge", edge_id=_name_in_key(key, edge_id, "edge id"))
        case _:
            raise _invalid(key, "unknown layout or topic")


__all__ = [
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
]
