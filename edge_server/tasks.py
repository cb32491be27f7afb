"""Goals for the demo fleet: pick-up / drop-off cycles over a scenario's stations.

Stations whose name starts with `dropoff_prefix` ("dock" by default) are drop-offs, the others pick-ups;
when one kind is missing, every station serves as that kind. Each robot alternates a pick-up and a
drop-off, starting with a pick-up (after the scenario's own goal, if it has one). The choice:

- never the station the robot was last sent to (unless the scenario has a single station);
- avoids stations another robot is heading for now, when a free one of the kind exists;
- otherwise uniformly random, from a per-robot generator seeded with (seed, robot id), so one robot's
  sequence does not depend on how the calls of different robots interleave (only through the
  avoidance of busy stations).

With parking spots (a scenario's `[[parking]]`), stations are exclusive: a robot is never sent to a
station another robot is heading for or standing at. A robot whose next kind has no free station goes to
the free parking spot nearest to where it stands (`next_goal`), and waits
there, out of the aisles, until one is free; `next_goal` returns None while it waits (it keeps its spot),
and the robots that have waited longest get the stations first (`waiting_since`, which the caller sorts
by). No parking spot free either: the robot stays where it is and keeps its station. Without parking
spots the choice falls back to a busy station, as above.

Goal ids are "<robot>-g<n>", n counting from 1 per robot. The generator's position (`export_state` /
`restore_state`, a `TaskState`) is saved with the edge's state (edge_server.persist), and a standby that
takes over continues after the other edge's goals (`adopt`).
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable, Sequence
from typing import Literal

import msgspec

from shared.maps.scenario import ScenarioRobot, Station
from shared.messages import Goal

log = logging.getLogger(__name__)

TaskKind = Literal["pickup", "dropoff"]


class TaskState(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Where the task generator is: per robot, goals issued, next kind, stations, generator state.
    Stations are named ("" for none)."""

    goal_count: dict[str, int] = {}
    next_kind: dict[str, str] = {}
    target: dict[str, str] = {}
    last: dict[str, str] = {}
    current_goal: dict[str, tuple[str, str]] = {}
    rng: dict[str, list[int]] = {}  # random.Random.getstate()[1] per robot
    park: dict[str, str] = {}  # the parking spot each waiting robot holds
    waiting: dict[str, int] = {}  # since when each robot waits for a free station (ns)


class TaskGenerator:
    """Hands every robot its next goal (module docstring for the rules)."""

    def __init__(
        self,
        stations: Sequence[Station],
        *,
        seed: int = 0,
        dropoff_prefix: str = "dock",
        robots: Sequence[ScenarioRobot] = (),
        parking: Sequence[Station] = (),
        distance: Callable[[Station, tuple[float, float]], float] | None = None,
    ) -> None:
        self.stations = tuple(stations)
        self.parking = tuple(parking)
        self._distance = distance or (lambda spot, xy: math.dist(spot.position, xy))
        self.robots = {r.robot_id: r for r in robots}
        self.seed = seed
        dropoffs = tuple(s for s in self.stations if s.name.startswith(dropoff_prefix))
        pickups = tuple(s for s in self.stations if not s.name.startswith(dropoff_prefix))
        self.pools: dict[TaskKind, tuple[Station, ...]] = {
            "pickup": pickups or self.stations,
            "dropoff": dropoffs or self.stations,
        }
        self._rngs: dict[str, random.Random] = {}
        self._goal_count: dict[str, int] = {}
        self._next_kind: dict[str, TaskKind] = {}
        self._target: dict[str, Station | None] = {}  # where each robot is heading now
        self._last: dict[str, str] = {}  # the name of the station each robot was last sent to
        self._current_goal: dict[str, tuple[str, Station | None]] = {}  # robot: (goal id, station)
        self._park: dict[str, Station] = {}  # the parking spot each waiting robot holds
        self._waiting: dict[str, int] = {}  # since when each robot waits for a free station (ns)
        self.changes = 0  # counts every change of who heads for which station or spot (`changes`)

    def _rng(self, robot_id: str) -> random.Random:
        rng = self._rngs.get(robot_id)
        if rng is None:
            rng = self._rngs[robot_id] = random.Random(f"{self.seed}:{robot_id}")
        return rng

    def _goal_id(self, robot_id: str) -> str:
        n = self._goal_count.get(robot_id, 0) + 1
        self._goal_count[robot_id] = n
        return f"{robot_id}-g{n}"

    def first_goal(
        self, robot: ScenarioRobot | str, now_ns: int = 0, xy: tuple[float, float] | None = None
    ) -> Goal | None:
        """The scenario robot's own `goal` if it has one, else its first pick-up (or parking spot, or
        None: the module docstring). A robot given by id is looked up in the `robots` the generator was
        built with (none there: no own goal). `xy`: where the robot stands (`next_goal`)."""
        if isinstance(robot, str):
            robot = self.robots.get(robot) or ScenarioRobot(robot, (0.0, 0.0, 0.0))
        if robot.goal is None:
            return self.next_goal(robot.robot_id, now_ns, xy)
        self._target[robot.robot_id] = None
        goal_id = self._goal_id(robot.robot_id)
        self._current_goal[robot.robot_id] = (goal_id, None)
        x, y = robot.goal
        return Goal(robot_id=robot.robot_id, goal_id=goal_id, stamp_ns=now_ns, x_m=x, y_m=y)

    def _choose(self, robot_id: str, kind: TaskKind) -> Station | None:
        """A station of `kind` for the robot; None: none is free and the robot should park."""
        pool = self.pools[kind]
        last = self._last.get(robot_id)
        busy = {s.name for r, s in self._target.items() if r != robot_id and s is not None}
        # When this kind has only the station just left, any other station beats going nowhere.
        fresh = (
            [s for s in pool if s.name != last] or [s for s in self.stations if s.name != last] or list(pool)
        )
        free = [s for s in fresh if s.name not in busy]
        if not free and self.parking:
            return None
        return self._rng(robot_id).choice(free or fresh)

    def next_goal(self, robot_id: str, now_ns: int, xy: tuple[float, float] | None = None) -> Goal | None:
        """The robot's next goal: the next kind in its cycle, at a station chosen by the rules above, or
        a parking spot to wait at, the nearest to `xy` (where the robot stands; None: its last station,
        else its start) by the generator's `distance` (default: as the crow flies); None: the robot
        waits where it is (it has its spot, none is free, or where it stands is not known). Raises
        ValueError when the generator has no stations."""
        if not self.stations:
            raise ValueError("the task generator has no stations")
        kind = self._next_kind.get(robot_id, "pickup")
        station = self._choose(robot_id, kind)
        if station is None:
            return self._wait(robot_id, now_ns, xy)
        self._park.pop(robot_id, None)
        self._waiting.pop(robot_id, None)
        self.changes += 1
        self._next_kind[robot_id] = "dropoff" if kind == "pickup" else "pickup"
        self._target[robot_id] = station
        self._last[robot_id] = station.name
        goal_id = self._goal_id(robot_id)
        self._current_goal[robot_id] = (goal_id, station)
        log.debug("goal %s: %s at %s", goal_id, kind, station.name)
        x, y = station.position
        return Goal(robot_id=robot_id, goal_id=goal_id, stamp_ns=now_ns, x_m=x, y_m=y)

    def _wait(self, robot_id: str, now_ns: int, xy: tuple[float, float] | None) -> Goal | None:
        """No station is free for the robot: the goal to a parking spot, or None (it has one, or none
        is free)."""
        self._waiting.setdefault(robot_id, now_ns)
        if robot_id in self._park:
            return None
        taken = {s.name for s in self._park.values()}
        free = [s for s in self.parking if s.name not in taken]
        if not free:
            return None
        here = xy or self._where(robot_id)
        if here is None:
            return None  # where it stands is not known yet: it waits for that, and is asked again
        spot = min(free, key=lambda s: self._distance(s, here))
        self._park[robot_id] = spot
        self._target[robot_id] = None
        self.changes += 1
        goal_id = self._goal_id(robot_id)
        self._current_goal[robot_id] = (goal_id, None)
        log.debug("goal %s: park at %s", goal_id, spot.name)
        return Goal(
            robot_id=robot_id, goal_id=goal_id, stamp_ns=now_ns, x_m=spot.position[0], y_m=spot.position[1]
        )

    def _where(self, robot_id: str) -> tuple[float, float] | None:
        """Where the robot stands, as far as the generator knows: its last station, else its start."""
        last = self._last.get(robot_id)
        for s in self.stations:
            if s.name == last:
                return s.position
        robot = self.robots.get(robot_id)
        return None if robot is None else robot.start[:2]

    def waiting_since(self, robot_id: str) -> int | None:
        """Since when the robot has waited for a free station (ns; None: it does not wait)."""
        return self._waiting.get(robot_id)

    def parking_spot(self, robot_id: str) -> Station | None:
        """The parking spot the robot holds (heading for it or at it; None: none)."""
        return self._park.get(robot_id)

    def release(self, robot_id: str) -> None:
        """The robot no longer heads for its station or spot (it is gone): others may be sent there."""
        self._target.pop(robot_id, None)
        self._park.pop(robot_id, None)
        self._waiting.pop(robot_id, None)
        self.changes += 1

    def target(self, robot_id: str) -> Station | None:
        """The station the robot is heading for now (None: none, or a scenario goal)."""
        return self._target.get(robot_id)

    def current_goal_id(self, robot_id: str) -> str | None:
        """The id of the latest goal issued to the robot (None: none yet)."""
        current = self._current_goal.get(robot_id)
        return None if current is None else current[0]

    def station_of(self, goal_id: str) -> Station | None:
        """The station of a robot's latest goal, by its id (None for scenario goals, older goals and
        unknown ids)."""
        for gid, station in self._current_goal.values():
            if gid == goal_id:
                return station
        return None

    # ---- its position --------------------------------------------------------------------------------
    def export_state(self) -> TaskState:
        """The generator's position (what `restore_state` puts it back to)."""
        return TaskState(
            goal_count=dict(self._goal_count),
            next_kind=dict(self._next_kind),
            target={r: s.name if s is not None else "" for r, s in self._target.items()},
            last=dict(self._last),
            current_goal={
                r: (g, s.name if s is not None else "") for r, (g, s) in self._current_goal.items()
            },
            rng={r: list(rng.getstate()[1]) for r, rng in self._rngs.items()},
            park={r: s.name for r, s in self._park.items()},
            waiting=dict(self._waiting),
        )

    def restore_state(self, state: TaskState) -> None:
        """Go where `state` says; stations and spots this generator does not have count as none."""
        stations = {s.name: s for s in self.stations}
        spots = {s.name: s for s in self.parking}
        self._park = {r: spots[n] for r, n in state.park.items() if n in spots}
        self._waiting = dict(state.waiting)
        self.changes += 1
        self._goal_count = dict(state.goal_count)
        self._next_kind = {r: "dropoff" if k == "dropoff" else "pickup" for r, k in state.next_kind.items()}
        self._target = {r: stations.get(n) for r, n in state.target.items()}
        self._last = dict(state.last)
        self._current_goal = {r: (g, stations.get(n)) for r, (g, n) in state.current_goal.items()}
        self._rngs = {}
        for rid, words in state.rng.items():
            rng = random.Random()
            rng.setstate((3, tuple(words), None))
            self._rngs[rid] = rng

    def adopt(self, goal: Goal) -> None:
        """Continue after `goal`, another edge's goal for its robot (a standby taking over): later goal ids
        count on from its "<robot>-g<n>", and a goal at a station counts as that station's task (the next
        is the other kind; others avoid it while the robot heads there)."""
        rid = goal.robot_id
        prefix = f"{rid}-g"
        if goal.goal_id.startswith(prefix) and goal.goal_id[len(prefix) :].isdigit():
            n = int(goal.goal_id[len(prefix) :])
            self._goal_count[rid] = max(self._goal_count.get(rid, 0), n)
        station = next(
            (
                s
                for s in self.stations
                if abs(s.position[0] - goal.x_m) + abs(s.position[1] - goal.y_m) < 1e-3
            ),
            None,
        )
        spot = next((s for s in self.parking if math.dist(s.position, (goal.x_m, goal.y_m)) < 1e-3), None)
        if spot is not None:  # it was parked to wait: it waits on
            self._park[rid] = spot
            self._waiting.setdefault(rid, goal.stamp_ns)
        self._target[rid] = station
        self._current_goal[rid] = (goal.goal_id, station)
        self.changes += 1
        if station is not None:
            self._last[rid] = station.name
            dropoff, pickup = station in self.pools["dropoff"], station in self.pools["pickup"]
            if dropoff != pickup:  # a station of one kind only: the next task is the other kind
                self._next_kind[rid] = "pickup" if dropoff else "dropoff"


__all__ = ["TaskGenerator", "TaskKind", "TaskState"]
