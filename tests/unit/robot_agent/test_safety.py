"""The safety distance held on board (robot_agent.safety): the speed cap itself, and two and four real
agents (on an in-memory bus, their simulated bodies and sensors) driven straight at each other, which
keep the gap with the cap and lose it without."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from robot_agent.agent import RobotAgent
from robot_agent.config import AgentConfig
from robot_agent.safety import SafetyConfig, governed, inflated_scan, safe_speed
from shared.codec import encode
from shared.keys import Keys
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Scenario, ScenarioRobot
from shared.membus import MemoryBus
from shared.messages import Route

pytestmark = pytest.mark.timeout(60)

CFG = SafetyConfig(distance_m=0.3, buffer_m=0.1, horizon_s=1.0)
KEYS = Keys("demo")
TICK_NS = 50_000_000


def test_the_speed_towards_a_robot_ahead_falls_with_the_gap_and_stops_outside_the_safety_distance() -> None:
    me = (0.0, 0.0, 0.0)

    def ahead(gap: float) -> list[tuple[float, float, float]]:  # my radius 0.25, its 0.25
        return [(0.5 + gap, 0.0, 0.25)]

    assert safe_speed(0.5, me, 0.25, ahead(1.0), CFG) == 0.5
    assert safe_speed(0.5, me, 0.25, ahead(0.6), CFG) == pytest.approx(0.2)
    assert safe_speed(0.5, me, 0.25, ahead(0.39), CFG) == 0.0
    assert safe_speed(0.5, me, 0.25, ahead(0.1), CFG) == 0.0  # already too close: no closer


def test_only_the_part_of_the_speed_that_closes_the_gap_is_capped() -> None:
    me = (0.0, 0.0, 0.0)
    behind = [(-0.7, 0.0, 0.25)]
    beside = [(0.0, 0.7, 0.25)]
    at_60 = [(0.8 * math.cos(math.pi / 3), 0.8 * math.sin(math.pi / 3), 0.25)]  # gap 0.3: no room
    assert safe_speed(0.5, me, 0.25, behind, CFG) == 0.5
    assert safe_speed(0.5, me, 0.25, beside, CFG) == 0.5
    assert safe_speed(0.5, me, 0.25, at_60, CFG) == 0.0
    at_60_far = [(1.0 * math.cos(math.pi / 3), 1.0 * math.sin(math.pi / 3), 0.25)]  # gap 0.5
    # room 0.5 - 0.3 - 0.1·cos 60° = 0.15 m to close at v·cos 60°
    assert safe_speed(0.5, me, 0.25, at_60_far, CFG) == pytest.approx(0.15 / 0.5)
    assert safe_speed(0.5, me, 0.25, np.zeros((0, 3)), CFG) == 0.5
    assert safe_speed(0.5, me, 0.25, [(0.6, 0.0, 0.25)], SafetyConfig(distance_m=0.0)) == 0.5
    assert safe_speed(-0.2, me, 0.25, [(0.6, 0.0, 0.25)], CFG) == -0.2  # backing away


def test_the_tracker_s_turn_scales_with_its_speed_and_the_behaviours_turn_is_kept() -> None:
    me, other = (0.0, 0.0, 0.0), [(1.1, 0.0, 0.25)]  # gap 0.6: 0.2 m/s
    v, w = governed(0.5, 0.4, tracking=True, pose=me, radius_m=0.25, others=other, cfg=CFG)
    assert (v, w) == (pytest.approx(0.2), pytest.approx(0.16))  # type: ignore[comparison-overlap]
    slowed = SafetyConfig(buffer_m=0.1, slide_below=0.3)  # 0.2 of 0.5 is over 30 %: the turn stays
    v, w = governed(0.5, 0.4, tracking=False, pose=me, radius_m=0.25, others=other, cfg=slowed)
    assert v == pytest.approx(0.2) and w == 0.4


def test_a_slowed_robot_the_behaviours_drive_turns_onto_the_tangent_nearer_its_heading() -> None:
    cfg = SafetyConfig(slide_below=0.9, turn_gain=2.0, turn_rate_radps=1.5)
    other = [(1.1, 0.1, 0.25)]  # ahead, a little to the left: the tangent to the right is nearer
    v, w = governed(0.5, 0.4, tracking=False, pose=(0.0, 0.0, 0.0), radius_m=0.25, others=other, cfg=cfg)
    assert v == pytest.approx(safe_speed(0.5, (0.0, 0.0, 0.0), 0.25, other, cfg))
    assert w == -1.5  # a quarter turn to the right, at the turn rate
    v, w = governed(0.5, 0.4, tracking=False, pose=(0.0, 0.0, 1.4), radius_m=0.25, others=other, cfg=cfg)
    assert v == pytest.approx(0.5) and w == 0.4  # heading almost along the tangent: no cap, no turn


@pytest.mark.parametrize(
    "field,value",
    [
        ("distance_m", -0.1),
        ("buffer_m", math.nan),
        ("horizon_s", 0.0),
        ("turn_gain", -1.0),
        ("slide_below", 1.5),
    ],
)
def test_a_bad_safety_setting_is_refused_with_its_name(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        SafetyConfig(**{field: value})


# ---- real agents, driven at each other -------------------------------------------------------------------
def _hall(robots: list[ScenarioRobot]) -> Scenario:
    grid = OccupancyGrid(np.zeros((40, 60), dtype=np.int8), resolution_m=0.5)  # 30 m x 20 m, empty
    return Scenario("hall", grid, tuple(robots), (), (), Path("hall.toml"))


def _drive(
    starts: list[tuple[float, float, float]],
    goals: list[tuple[float, float]],
    distance_m: float,
    seconds: float,
) -> tuple[float, bool]:
    """Agents r1.. from `starts`, each sent one route straight to its goal: the closest true gap between
    any two over `seconds` of 20 Hz ticks, and whether every one arrived."""
    robots = [ScenarioRobot(f"r{k + 1}", s) for k, s in enumerate(starts)]
    scenario = _hall(robots)
    bus = MemoryBus()
    edge = bus.transport()
    cfg = AgentConfig(safety=SafetyConfig(distance_m=distance_m))
    agents = [
        RobotAgent(r.robot_id, scenario, bus.transport(), config=cfg, seed=k) for k, r in enumerate(robots)
    ]
    try:
        now = time.time_ns()
        for r, goal in zip(robots, goals, strict=True):
            route = Route(r.robot_id, 1, now, 0, [r.start[:2], goal], 2, 120.0, goal_id="g")
            edge.put(KEYS.route(r.robot_id), encode(route))
        closest = math.inf
        for _ in range(int(seconds * 20)):
            now += TICK_NS
            for a in agents:
                a.tick(now)
            xy = np.array([a.pose[:2] for a in agents])
            i, j = np.triu_indices(len(agents), k=1)
            closest = min(closest, float((np.hypot(*(xy[i] - xy[j]).T) - 0.5).min()))
        return closest, all(a.goals_reached == 1 for a in agents)
    finally:
        for a in agents:
            a.close()
        edge.close()


HEAD_ON = ([(5.0, 10.0, 0.0), (15.0, 10.0, math.pi)], [(15.0, 10.0), (5.0, 10.0)])
CROSSING = (
    [(5.0, 10.0, 0.0), (15.0, 10.0, math.pi), (10.0, 5.0, math.pi / 2), (10.0, 15.0, -math.pi / 2)],
    [(15.0, 10.0), (5.0, 10.0), (10.0, 15.0), (10.0, 5.0)],
)


@pytest.mark.parametrize("case", [HEAD_ON, CROSSING], ids=["two head-on", "four crossing"])
def test_agents_driven_at_each_other_keep_the_safety_distance(
    case: tuple[list[tuple[float, float, float]], list[tuple[float, float]]],
) -> None:
    starts, goals = case
    closest, arrived = _drive(starts, goals, 0.3, 60.0)
    assert closest >= 0.3
    assert arrived  # they slid round each other: no deadlock
    closest, arrived = _drive(starts, goals, 0.0, 60.0)
    assert closest < 0.3 and arrived  # without the safety distance their avoidance alone does not keep it


def test_the_decisions_scan_ends_at_other_robots_grown_by_the_safety_distance() -> None:
    angles = np.array([0.0, math.pi / 2, math.pi])
    ranges = np.array([5.0, 5.0, 1.0])
    others = [(2.0, 0.0, 0.25)]  # 2 m ahead of a robot at the origin facing +x
    got = inflated_scan((0.0, 0.0, 0.0), angles, ranges, others, 0.3)
    assert got.tolist() == [pytest.approx(2.0 - 0.55), 5.0, 1.0]  # ahead: the grown disc; the rest kept
    assert inflated_scan((0.0, 0.0, 0.0), angles, ranges, others, 0.0) is ranges
    inside = inflated_scan((1.6, 0.0, 0.0), angles, ranges, others, 0.3)  # 0.4 m off the disc: inside
    assert inside[0] == 0.0 and inside[2] == 1.0  # towards it: at once; away from it: what it hit
