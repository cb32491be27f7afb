"""What a message must be before the edge handles it, and what happens when handling it fails: the
bounds its payload is decoded under (`WireBounds`: on the map plus a margin, stamped near the edge's
clock after its robot's clock offset), whether a position lies on the map (`MapArea`), and the fault
isolation around every handler (`Guard`: an exception is counted and logged, the loop goes on)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol

from edge_server.fleet_state import FleetState
from shared.bounds import Bounds
from shared.codec import DecodeError, key_robot_id
from shared.keys import RobotTopic
from shared.maps.grid import OccupancyGrid
from shared.messages import Pose, Sightings

log = logging.getLogger(__name__)

_ON_ROBOT_CLOCK = frozenset({RobotTopic.POSE, RobotTopic.SIGHTINGS, RobotTopic.STATUS})  # what robots stamp


class Rejects(Protocol):
    """Where refused messages are counted (edge_server.metrics.EdgeMetrics)."""

    def on_reject(self, key_kind: str, reason: str, *, detail: str = "") -> None: ...


class Guard:
    """Runs one message's handler: an exception in it is counted ("handler_error") and logged (the first
    few with their traceback), and the loop goes on with the next message."""

    def __init__(self, rejects: Rejects) -> None:
        self._rejects = rejects
        self.errors = 0  # messages whose handling raised

    def __call__(self, topic: str, handler: Callable[..., None], *args: Any) -> None:
        try:
            handler(*args)
        except Exception as err:  # one bad message, or a bug it hits, never stops the edge
            self._rejects.on_reject(topic, "handler_error", detail=f"{type(err).__name__}: {err}")
            self.errors += 1
            if self.errors <= 3:  # the first few with their traceback; the count goes on
                log.exception("handling a %s message failed (%d so far)", topic, self.errors)


class WireBounds:
    """The `Bounds` a payload is decoded under: `base`, on the edge's clock now and, for what robots
    stamp, after the robot's clock offset as it last reported it (`state.clock_offsets`)."""

    def __init__(self, base: Bounds, state: FleetState) -> None:
        self._base = base
        self._state = state

    def __call__(self, key: str, now_ns: int) -> Bounds:
        try:
            rid = key_robot_id(key)
        except DecodeError:
            rid = None  # decoding the key fails again, and names why
        offset_ns = 0  # goals come from clients, routes and maps from edges: on their own clocks
        if rid is not None and key.rsplit("/", 1)[-1] in _ON_ROBOT_CLOCK:
            offset_ns = self._state.offset_ns(rid)
        return replace(self._base, now_ns=now_ns, clock_offset_ns=offset_ns)


@dataclass(frozen=True)
class MapArea:
    """The base map's area: a robot is on its map, so a position off it is garbage (and huge coordinates
    would overflow grid casts)."""

    grid: OccupancyGrid

    def __call__(self, x_m: float, y_m: float) -> bool:
        width_m, height_m = self.grid.size_m
        return 0.0 <= x_m - self.grid.origin_x_m < width_m and 0.0 <= y_m - self.grid.origin_y_m < height_m


def position(msg: Pose | Sightings) -> tuple[float, float]:
    """Where a pose puts its robot, or where a scan was taken from (metres, map frame)."""
    return (msg.x_m, msg.y_m) if isinstance(msg, Pose) else (msg.origin_x_m, msg.origin_y_m)


__all__ = ["Guard", "MapArea", "Rejects", "WireBounds", "position"]
