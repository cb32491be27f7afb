"""Pick-up / drop-off goals over a scenario's stations (edge_server.tasks)."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge_server.tasks import TaskGenerator
from shared.maps.scenario import ScenarioRobot, Station
from shared.messages import Goal

STATIONS = (
    Station("shelf-a", (1.0, 1.0)),
    Station("shelf-b", (2.0, 1.0)),
    Station("shelf-c", (3.0, 1.0)),
    Station("dock-1", (1.0, 9.0)),
    Station("dock-2", (2.0, 9.0)),
)
BY_POSITION = {s.position: s.name for s in STATIONS}


def _names(gen: TaskGenerator, robot_id: str, n: int) -> list[str]:
    out = []
    for k in range(n):
        goal = gen.next_goal(robot_id, k)
        out.append(BY_POSITION[(goal.x_m, goal.y_m)])
    return out


def test_robots_alternate_pickups_and_dropoffs_never_repeating_a_station() -> None:
    gen = TaskGenerator(STATIONS, seed=1)
    names = _names(gen, "r1", 40)
    for k, name in enumerate(names):
        assert name.startswith("dock") == (k % 2 == 1), names  # pick-up first
    assert all(a != b for a, b in itertools.pairwise(names))
    assert {n for n in names if n.startswith("shelf")} == {"shelf-a", "shelf-b", "shelf-c"}


def test_goal_ids_are_unique_per_robot_and_count_from_one() -> None:
    gen = TaskGenerator(STATIONS, seed=0)
    ids = [gen.next_goal("r1", 0).goal_id for _ in range(3)] + [gen.next_goal("r2", 0).goal_id]
    assert ids == ["r1-g1", "r1-g2", "r1-g3", "r2-g1"]
    goal = gen.next_goal("r1", 123)
    assert goal.robot_id == "r1" and goal.stamp_ns == 123 and goal.goal_id == "r1-g4"
    assert gen.current_goal_id("r1") == "r1-g4"
    assert gen.station_of("r1-g4") == gen.target("r1")
    assert gen.station_of("r1-g1") is None


def test_deterministic_for_a_seed_and_independent_of_interleaving() -> None:
    stations = (*STATIONS, *(Station(f"shelf-{k}", (k, 5.0)) for k in range(4, 20)))
    a, b = TaskGenerator(stations, seed=7), TaskGenerator(stations, seed=7)
    assert [a.next_goal("r1", 0) for _ in range(10)] == [b.next_goal("r1", 0) for _ in range(10)]
    other = TaskGenerator(stations, seed=8)
    first = [(g.x_m, g.y_m) for g in (TaskGenerator(stations, seed=7).next_goal("r1", 0) for _ in range(20))]
    assert [(g.x_m, g.y_m) for g in (other.next_goal("r1", 0) for _ in range(20))] != first
    # The same interleaving of robots gives the same goals.
    runs = []
    for _ in range(2):
        gen = TaskGenerator(stations, seed=7)
        runs.append([gen.next_goal(r, 0) for _ in range(10) for r in ("r1", "r2", "r3")])
    assert runs[0] == runs[1]


def test_first_goal_uses_the_scenario_goal_then_cycles() -> None:
    gen = TaskGenerator(STATIONS, seed=0)
    robot = ScenarioRobot("r1", (0.0, 0.0, 0.0), goal=(4.0, 4.0))
    first = gen.first_goal(robot, now_ns=5)
    assert (first.x_m, first.y_m, first.goal_id, first.stamp_ns) == (4.0, 4.0, "r1-g1", 5)
    assert gen.target("r1") is None
    second = gen.next_goal("r1", 6)
    assert BY_POSITION[(second.x_m, second.y_m)].startswith("shelf") and second.goal_id == "r1-g2"
    plain = gen.first_goal(ScenarioRobot("r2", (0.0, 0.0, 0.0)))
    assert BY_POSITION[(plain.x_m, plain.y_m)].startswith("shelf")


def test_first_goal_by_robot_id_uses_the_known_scenario_robots() -> None:
    gen = TaskGenerator(STATIONS, seed=0, robots=[ScenarioRobot("r1", (0.0, 0.0, 0.0), goal=(4.0, 4.0))])
    assert gen.first_goal("r1", 9).x_m == 4.0
    unknown = gen.first_goal("r9", 9)
    assert BY_POSITION[(unknown.x_m, unknown.y_m)].startswith("shelf") and unknown.goal_id == "r9-g1"


def test_two_robots_are_not_sent_to_the_same_station_when_avoidable() -> None:
    gen = TaskGenerator(STATIONS, seed=3)
    for _ in range(30):
        targets = []
        for robot in ("r1", "r2", "r3"):
            gen.next_goal(robot, 0)
            station = gen.target(robot)
            assert station is not None
            targets.append(station.name)
        # Three shelves for three robots: the pick-ups never collide; two docks for three robots can.
        if all(t.startswith("shelf") for t in targets):
            assert len(set(targets)) == 3, targets


def test_busy_station_is_shared_when_nothing_else_is_free_and_release_frees_it() -> None:
    stations = (Station("shelf-a", (1.0, 1.0)), Station("shelf-b", (2.0, 1.0)), Station("dock-1", (5.0, 5.0)))
    gen = TaskGenerator(stations, seed=0)
    gen.next_goal("r1", 0)
    gen.next_goal("r1", 0)  # r1 heads for dock-1, the only drop-off
    gen.next_goal("r2", 0)
    gen.next_goal("r2", 0)
    assert gen.target("r1") == gen.target("r2") == stations[2]  # unavoidable
    gen.next_goal("r1", 0)
    r1_shelf = gen.target("r1")
    assert r1_shelf is not None
    gen.release("r1")
    assert gen.target("r1") is None
    gen.next_goal("r2", 0)
    assert gen.target("r2") is not None


def test_missing_kind_falls_back_to_any_station() -> None:
    only_shelves = (Station("a", (1.0, 1.0)), Station("b", (2.0, 1.0)))
    gen = TaskGenerator(only_shelves, seed=0)
    names = [gen.next_goal("r1", 0).x_m for _ in range(6)]
    assert all(a != b for a, b in itertools.pairwise(names))
    assert gen.pools["dropoff"] == only_shelves
    single = TaskGenerator((Station("dock-1", (1.0, 1.0)),), seed=0)
    assert single.next_goal("r1", 0).x_m == single.next_goal("r1", 0).x_m == 1.0  # nothing else exists
    custom = TaskGenerator(STATIONS, seed=0, dropoff_prefix="shelf")
    assert {s.name for s in custom.pools["dropoff"]} == {"shelf-a", "shelf-b", "shelf-c"}


def test_no_stations() -> None:
    gen = TaskGenerator((), seed=0)
    with pytest.raises(ValueError):
        gen.next_goal("r1", 0)
    assert gen.first_goal(ScenarioRobot("r1", (0.0, 0.0, 0.0), goal=(1.0, 1.0))).x_m == 1.0


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32), st.lists(st.sampled_from(["r1", "r2", "r3"]), min_size=1, max_size=60))
def test_never_the_same_station_twice_in_a_row_for_any_call_order(seed: int, calls: list[str]) -> None:
    gen = TaskGenerator(STATIONS, seed=seed)
    last: dict[str, str] = {}
    for robot in calls:
        gen.next_goal(robot, 0)
        station = gen.target(robot)
        assert station is not None and station.name != last.get(robot)
        last[robot] = station.name


# ---- exclusive stations with parking spots ----------------------------------------------------------
SHELF, DOCK = Station("shelf-a", (1.0, 1.0)), Station("dock-1", (9.0, 1.0))
SPOTS = (Station("park-1", (1.0, 5.0)), Station("park-2", (9.0, 5.0)))


def _parked() -> TaskGenerator:
    robots = [ScenarioRobot(r, (x, 0.0, 0.0)) for r, x in (("r1", 0.0), ("r2", 8.0), ("r3", 2.0))]
    return TaskGenerator((SHELF, DOCK), seed=0, robots=robots, parking=SPOTS)


def test_with_parking_a_taken_station_sends_the_robot_to_the_nearest_free_spot_to_wait() -> None:
    gen = _parked()
    g1 = gen.first_goal("r1", 0)
    assert g1 is not None and gen.target("r1") == SHELF
    g2 = gen.first_goal("r2", 10)  # the only shelf is taken: r2 parks, nearest its start (x 8)
    assert g2 is not None and (g2.x_m, g2.y_m) == SPOTS[1].position and g2.goal_id == "r2-g1"
    assert gen.parking_spot("r2") == SPOTS[1] and gen.target("r2") is None and gen.waiting_since("r2") == 10
    g3 = gen.first_goal("r3", 20)  # nearest is park-1 (x 1) for its start at x 2
    assert g3 is not None and (g3.x_m, g3.y_m) == SPOTS[0].position
    assert gen.next_goal("r2", 30) is None  # still nothing free: it waits where it has been sent
    assert gen.waiting_since("r2") == 10 and gen.current_goal_id("r2") == "r2-g1"
    g = gen.next_goal("r1", 40)  # r1 leaves the shelf for the dock
    assert g is not None and gen.target("r1") == DOCK
    g = gen.next_goal("r2", 50)  # the shelf is free again: the waiting robot gets it, leaving its spot
    assert g is not None and (g.x_m, g.y_m) == SHELF.position and g.goal_id == "r2-g2"
    assert gen.parking_spot("r2") is None and gen.waiting_since("r2") is None and gen.target("r2") == SHELF
    assert gen.next_goal("r3", 60) is None  # both stations taken now


def test_with_parking_a_robot_that_finds_no_free_spot_stays_and_keeps_its_station() -> None:
    gen = TaskGenerator((SHELF, DOCK), seed=0, parking=SPOTS[:1])
    assert gen.next_goal("r1", 0) is not None  # r1: the shelf
    assert gen.next_goal("r2", 0) is None  # nothing free, and where r2 stands is not known: no spot yet
    assert gen.parking_spot("r2") is None and gen.waiting_since("r2") == 0
    assert gen.next_goal("r2", 0, xy=(3.0, 3.0)) is not None  # now it is: the only spot
    assert gen.parking_spot("r2") == SPOTS[0] and gen.waiting_since("r2") == 0
    gen.next_goal("r1", 1)  # r1 to the dock
    assert gen.next_goal("r3", 2) is not None and gen.target("r3") == SHELF
    assert gen.next_goal("r3", 3) is None  # the dock is r1's and the spot r2's: r3 waits at the shelf
    assert gen.target("r3") == SHELF and gen.parking_spot("r3") is None and gen.waiting_since("r3") == 3
    assert gen.next_goal("r2", 4) is None  # the shelf is still r3's
    gen.release("r3")
    assert gen.waiting_since("r3") is None and gen.target("r3") is None


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 2**32), st.lists(st.sampled_from(["r1", "r2", "r3", "r4", "r5"]), min_size=1, max_size=80)
)
def test_with_parking_no_two_robots_ever_hold_one_station_or_spot(seed: int, calls: list[str]) -> None:
    spots = tuple(Station(f"park-{k}", (float(k), 20.0)) for k in range(3))
    gen = TaskGenerator(STATIONS, seed=seed, parking=spots)
    for k, rid in enumerate(calls):
        gen.next_goal(rid, k, xy=(float(k % 4), 0.0))
        robots = {"r1", "r2", "r3", "r4", "r5"}
        held = [gen.target(r) for r in robots] + [gen.parking_spot(r) for r in robots]
        names = [s.name for s in held if s is not None]
        assert len(names) == len(set(names)), names


def test_waiting_robots_and_their_spots_survive_export_restore_and_adopt() -> None:
    gen = _parked()
    for k, rid in enumerate(("r1", "r2", "r3")):
        gen.first_goal(rid, k)
    copy = TaskGenerator((SHELF, DOCK), seed=0, parking=SPOTS)
    copy.restore_state(gen.export_state())
    for rid in ("r1", "r2", "r3"):
        assert copy.parking_spot(rid) == gen.parking_spot(rid)
        assert copy.waiting_since(rid) == gen.waiting_since(rid)
    standby = TaskGenerator((SHELF, DOCK), seed=0, parking=SPOTS)
    standby.adopt(Goal("r2", "r2-g7", 5, *SPOTS[1].position))
    assert standby.parking_spot("r2") == SPOTS[1] and standby.waiting_since("r2") == 5
    g = standby.next_goal("r2", 9)  # the shelf is free for this generator: r2 goes
    assert g is not None and g.goal_id == "r2-g8" and standby.target("r2") == SHELF
