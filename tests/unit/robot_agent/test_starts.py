"""Start placement by robot id (issue 21): a robot the scenario does not list gets its start cell from its
id alone, so a fleet split over any number of processes or hosts starts where one `--count N` process
would put it, and no two robots start closer than twice the radius plus the safety distance."""

from __future__ import annotations

import itertools
import math

import pytest

from robot_agent.agent_cli import robot_ids
from robot_agent.fleet import extra_slot, spawn_starts, starts_by_id
from shared.maps.scenario import load_scenario
from tests.support.paths import ROOT

LARGE = load_scenario(ROOT / "scenarios" / "warehouse-large.toml")
SAFETY_GAP_M = 0.3  # issue 21's default gap between discs


def _split(ids: list[str], processes: int, *, interleaved: bool) -> list[list[str]]:
    if interleaved:
        return [ids[k::processes] for k in range(processes)]
    bounds = [round(i * len(ids) / processes) for i in range(processes + 1)]
    return [ids[a:b] for a, b in itertools.pairwise(bounds)]


@pytest.mark.parametrize(("processes", "interleaved"), [(1, False), (3, False), (3, True), (7, True)])
def test_any_split_into_processes_gives_every_robot_the_same_start(processes: int, interleaved: bool) -> None:
    ids = robot_ids(LARGE, ids=None, count=30)
    whole = starts_by_id(LARGE, ids)
    split: dict[str, tuple[float, float, float]] = {}
    for group in _split(ids, processes, interleaved=interleaved):
        split |= starts_by_id(LARGE, group)
    assert split == whole


def test_the_starts_of_one_count_process_are_kept() -> None:
    ids = robot_ids(LARGE, ids=None, count=30)
    listed = {r.robot_id: r.start for r in LARGE.robots}
    extra = [i for i in ids if i not in listed]
    spawned = spawn_starts(LARGE, len(extra), taken=[s[:2] for s in listed.values()])
    assert starts_by_id(LARGE, ids) == listed | dict(zip(extra, spawned, strict=True))


def test_no_two_robots_start_closer_than_two_radii_and_the_safety_gap() -> None:
    ids = robot_ids(LARGE, ids=None, count=50)
    starts = starts_by_id(LARGE, ids)
    radius = {r.robot_id: r.radius_m for r in LARGE.robots}
    for a, b in itertools.combinations(ids, 2):
        # robots the scenario does not list: 0.3 m, above the default radius
        gap = math.dist(starts[a][:2], starts[b][:2]) - radius.get(a, 0.3) - radius.get(b, 0.3)
        assert gap >= SAFETY_GAP_M, (a, b, gap)


@pytest.mark.parametrize("robot_id", ["agv7", "r0", "r01", "r2"])
def test_an_id_without_a_start_slot_is_refused_with_the_rule(robot_id: str) -> None:
    with pytest.raises(ValueError, match=r"named r<k> with k > 4"):
        extra_slot(robot_id, len(LARGE.robots))
