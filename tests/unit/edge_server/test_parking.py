"""Exclusive stations with parking spots, in a whole fleet (edge and agents on the in-memory bus): a
robot whose station is taken waits at a parking spot, never at or beside the station, and the robots that
waited longest are served first (edge_server.tasks, edge_server.plan_book)."""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from edge_server.parking import SpotDistances
from shared.maps import load_scenario
from tests.support.memfleet import MemFleet
from tests.support.paths import ROOT

DATA = Path(__file__).resolve().parents[2] / "data"
SCENARIO = """\
name = "parking"
[map]
file = "crossing.map"
resolution_m = 0.5

[[robots]]
id = "a"
start = [2.0, 6.0, 0.0]

[[robots]]
id = "b"
start = [2.0, 3.0, 0.0]

[[robots]]
id = "c"
start = [2.0, 9.0, 0.0]

[[stations]]
name = "shelf-a"
position = [8.0, 6.0]

[[stations]]
name = "dock-1"
position = [14.0, 6.0]

[[parking]]
name = "park"
first = [5.0, 1.5]
last = [5.0, 10.5]
count = 2
"""


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[MemFleet]:
    shutil.copy(DATA / "crossing.map", tmp_path / "crossing.map")
    (tmp_path / "s.toml").write_text(SCENARIO)
    f = MemFleet(load_scenario(tmp_path / "s.toml"), tasks=True)
    yield f
    f.close()


def test_robots_wait_at_spots_for_a_taken_station_and_the_longest_waiting_goes_first(fleet: MemFleet) -> None:
    tasks = fleet.edge.parts.tasks
    stations = {s.name: s.position for s in fleet.scenario.stations}
    spots = [s.position for s in fleet.scenario.parking]
    served: list[tuple[str, str]] = []  # (robot, station) in the order the robots were sent
    waited: dict[str, int] = {}  # robot -> since when it waited, as the generator first said
    parked: set[str] = set()
    heading: dict[str, str | None] = {}
    for _ in range(int(120 / 0.05)):
        fleet.tick()
        for rid, agent in fleet.agents.items():
            since = tasks.waiting_since(rid)
            if since is not None:
                waited.setdefault(rid, since)
            target = tasks.target(rid)
            name = None if target is None else target.name
            if name is not None and heading.get(rid) != name:
                served.append((rid, name))
            heading[rid] = name
            xy = (agent.robot.x, agent.robot.y)
            if any(math.dist(xy, s) < 0.1 for s in spots):
                parked.add(rid)
        at = {
            name: [r for r, a in fleet.agents.items() if math.dist((a.robot.x, a.robot.y), xy) < 0.8]
            for name, xy in stations.items()
        }
        assert all(len(rs) <= 1 for rs in at.values()), at  # never two robots at or beside one station
        holders = [tasks.target(r) for r in fleet.agents]
        names = [s.name for s in holders if s is not None]
        assert len(names) == len(set(names)), names
    assert parked >= {"b", "c"}, parked  # the two that found the shelf taken drove to their spots
    shelf_order = [rid for rid, name in served if name == "shelf-a"]
    first, *rest = shelf_order[:3]
    assert first not in waited or waited[first] > min(waited.values()), (served, waited)
    assert rest == sorted(set(fleet.agents) - {first}, key=lambda r: (waited[r], r)), (served, waited)
    assert sum(1 for _, name in served if name == "dock-1") >= 2, served


def test_spot_distances_follow_the_aisles_not_the_crow() -> None:
    narrow = load_scenario(ROOT / "scenarios" / "warehouse-narrow.toml")
    spots = {s.name: s for s in narrow.parking}
    distance = SpotDistances(narrow.grid, narrow.parking)
    dock = (26.0, 5.0)  # left of the wall; park-se-1 (32, 1.5) is 7 m away through it
    assert math.dist(dock, spots["park-se-1"].position) < 7.2
    assert distance(spots["park-se-1"], dock) > 30.0  # round by the door at y 19-21
    assert distance(spots["park-sw-17"], dock) == pytest.approx(4.1, abs=0.3)
    assert min(narrow.parking, key=lambda s: distance(s, dock)).name.startswith("park-sw")
    inside_a_shelf = (10.0, 8.5)  # off the search grid: as the crow flies
    assert distance(spots["park-sw-1"], inside_a_shelf) == pytest.approx(
        math.dist(spots["park-sw-1"].position, inside_a_shelf)
    )
