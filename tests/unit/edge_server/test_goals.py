"""Goals the edge cannot serve: outside the map (rejected at once, counted `off_map`), inside an obstacle
and unreachable (planned, failed with the planner's reason in the log, retried with a growing back-off,
never routed). The robot stays safe: no route for the bad goal, it holds when its lease runs out, no
collision; a valid goal afterwards is routed."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from shared.codec import encode
from shared.maps.scenario import load_scenario
from shared.messages import Goal
from tests.support.harness import CROSSING, KEYS, reject_count, routes_for, still_serving
from tests.support.memfleet import MemFleet as Fleet

# A 12 m x 6 m hall (0.5 m cells) with a sealed 2 m x 2 m room in its east part: its inside is free but
# no path leads there.
ROOM_ROWS = [
    "@" * 24,
    "@" + "." * 22 + "@",
    "@" + "." * 14 + "@@@@@@" + ".." + "@",
    "@" + "." * 14 + "@....@" + ".." + "@",
    "@" + "." * 14 + "@....@" + ".." + "@",
    "@" + "." * 14 + "@....@" + ".." + "@",
    "@" + "." * 14 + "@....@" + ".." + "@",
    "@" + "." * 14 + "@@@@@@" + ".." + "@",
    "@" + "." * 22 + "@",
    "@" + "." * 22 + "@",
    "@" + "." * 22 + "@",
    "@" * 24,
]


@pytest.fixture
def hall() -> Iterator[Fleet]:
    fleet = Fleet(load_scenario(CROSSING), tasks=False)
    fleet.step(0.5)
    yield fleet
    fleet.close()


@pytest.fixture
def room(tmp_path: Path) -> Iterator[Fleet]:
    rows = ",\n".join(f'  "{r}"' for r in ROOM_ROWS)
    path = tmp_path / "room.toml"
    path.write_text(
        f'name = "room"\n[map]\nresolution_m = 0.5\nrows = [\n{rows}\n]\n'
        '[[robots]]\nid = "a"\nstart = [2.0, 1.5, 0.0]\n'
    )
    fleet = Fleet(load_scenario(path), tasks=False)
    fleet.step(0.5)
    yield fleet
    fleet.close()


def _send_goal(fleet: Fleet, goal_id: str, x_m: float, y_m: float) -> None:
    fleet.probe.put(KEYS.goal("a"), encode(Goal("a", goal_id, fleet.now, x_m, y_m)))


def _assert_safe_and_held(fleet: Fleet) -> None:
    agent = fleet.agents["a"]
    assert agent.collisions_obstacle == 0
    assert agent.mode in ("idle", "holding", "arrived"), agent.mode
    assert abs(agent.robot.v_mps) < 0.05


@pytest.mark.parametrize(
    ("x_m", "y_m", "reason"),
    [
        (45.0, 5.0, "off_map"),
        (-0.1, 3.0, "off_map"),
        (40.0, 12.0, "off_map"),
        (100.0, 5.0, "out_of_range"),  # beyond the map's margin: refused by the schema's bounds
        (1e300, -1e300, "out_of_range"),
    ],
)
def test_a_goal_outside_the_map_is_rejected_and_counted(
    hall: Fleet, x_m: float, y_m: float, reason: str
) -> None:
    _send_goal(hall, "outside", x_m, y_m)
    hall.step(1.0)
    assert reject_count(hall, "goal", reason) == 1
    assert hall.edge.plans["a"].goal is None or hall.edge.plans["a"].goal.goal_id != "outside"
    assert not [r for r in routes_for(hall, "a") if r.goal_id == "outside"]
    still_serving(hall)


def test_a_goal_inside_an_obstacle_fails_with_a_logged_reason_and_the_robot_holds(
    hall: Fleet, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="edge_server.server")
    _send_goal(hall, "driving", 30.0, 9.0)
    hall.step(2.0)
    assert [r for r in routes_for(hall, "a") if r.goal_id == "driving"], "no route for a valid goal"
    _send_goal(hall, "in-wall", 0.1, 0.1)  # a cell of the outer wall
    hall.step(20.0)
    failures = [r.getMessage() for r in caplog.records if "to goal in-wall" in r.getMessage()]
    assert failures and all(m.endswith("goal_blocked") for m in failures), failures
    # retried with back-off (1, 2, 4, 8 s ...), not in a loop
    assert len(failures) <= 6, failures
    assert not [r for r in routes_for(hall, "a") if r.goal_id == "in-wall"]
    _assert_safe_and_held(hall)  # the lease of the old route ran out: the robot stopped
    still_serving(hall)


def test_an_unreachable_goal_fails_cleanly_and_a_reachable_one_is_served_after(
    room: Fleet, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="edge_server.server")
    _send_goal(room, "sealed", 9.0, 3.0)  # inside the sealed room
    room.step(12.0)
    failures = [r.getMessage() for r in caplog.records if "to goal sealed" in r.getMessage()]
    assert failures, "the planner never reported the unreachable goal"
    assert not [r for r in routes_for(room, "a") if r.goal_id == "sealed"]
    assert room.edge.plans["a"].failures >= 1
    _assert_safe_and_held(room)
    still_serving(room, goal_xy=(6.0, 4.5))
