"""New tasks go out a few per loop pass (`RouteConfig.tasks_per_pass`): robots that come up together get
their first tasks over several passes, those that waited longest first, each stamped with the pass that
gave it (its goal-to-route latency starts there); a robot that has a client's goal before its turn gets
no first task over it (edge_server.plan_book)."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from edge_server.routes import RouteConfig
from shared.codec import encode
from shared.keys import Keys
from shared.maps import load_scenario
from shared.messages import Goal
from tests.support.memfleet import MemFleet

DATA = Path(__file__).resolve().parents[2] / "data"
ROBOTS = [f"r{i}" for i in range(6)]
SCENARIO = (
    'name = "handout"\n[map]\nfile = "crossing.map"\nresolution_m = 0.5\n'
    + "".join(
        f'[[robots]]\nid = "{rid}"\nstart = [{2.0 + 2.5 * i}, 2.0, 0.0]\n' for i, rid in enumerate(ROBOTS)
    )
    + "".join(f'[[stations]]\nname = "s{i}"\nposition = [{3.0 + 5.0 * i}, 10.0]\n' for i in range(8))
)


def _fleet(tmp_path: Path, per_pass: int, **options: Any) -> MemFleet:
    """All six robots on the crossing floor with stations, `per_pass` tasks a pass; `options`: more
    edge options (MemFleet's)."""
    shutil.copy(DATA / "crossing.map", tmp_path / "crossing.map")
    (tmp_path / "s.toml").write_text(SCENARIO)
    return MemFleet(
        load_scenario(tmp_path / "s.toml"), tasks=True, routes=RouteConfig(tasks_per_pass=per_pass), **options
    )


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[MemFleet]:
    f = _fleet(tmp_path, per_pass=2)
    yield f
    f.close()


def _until_planned(fleet: MemFleet) -> None:
    """Tick until the edge has made its plans (the robots' tokens and poses came)."""
    for _ in range(20):
        fleet.tick()
        if fleet.edge.plans:
            return


def _with_goals(fleet: MemFleet) -> set[str]:
    return {rid for rid, plan in fleet.edge.plans.items() if plan.goal is not None}


def test_first_tasks_go_out_a_few_per_pass_each_stamped_by_its_pass(fleet: MemFleet) -> None:
    passes: list[set[str]] = []
    for _ in range(20):
        before = _with_goals(fleet)
        fleet.tick()
        new = _with_goals(fleet) - before
        if new:
            passes.append(new)
            goals = {rid: fleet.edge.plans[rid].goal for rid in new}
            assert all(g is not None and g.stamp_ns == fleet.now for g in goals.values())
            # each got a route in the pass that gave it its goal (answer_goals): none waits for the rest
            answered = {(r.robot_id, r.goal_id) for r in fleet.drain_routes()}
            assert {(rid, g.goal_id) for rid, g in goals.items() if g is not None} <= answered
        if len(before | new) == len(ROBOTS):
            break
    assert set(fleet.edge.plans) == set(ROBOTS)
    assert [len(p) for p in passes] == [2, 2, 2]  # 6 robots, 2 a pass, in 3 consecutive passes


def test_without_a_limit_every_new_robot_gets_its_first_task_in_one_pass(tmp_path: Path) -> None:
    fleet = _fleet(tmp_path, per_pass=0)
    try:
        _until_planned(fleet)
        assert set(fleet.edge.plans) == set(ROBOTS)
        assert _with_goals(fleet) == set(ROBOTS)
    finally:
        fleet.close()


def test_a_client_goal_before_its_turn_stands_and_no_first_task_replaces_it(tmp_path: Path) -> None:
    fleet = _fleet(tmp_path, per_pass=1)
    try:
        _until_planned(fleet)
        waiting = sorted(set(ROBOTS) - _with_goals(fleet))
        assert len(waiting) == len(ROBOTS) - 1
        last = waiting[-1]  # the last in line (ties go by id)
        fleet.probe.put(Keys("demo").goal(last), encode(Goal(last, "client-1", fleet.now, 30.0, 9.0)))
        for _ in range(2 * len(ROBOTS)):
            fleet.tick()
        assert _with_goals(fleet) == set(ROBOTS)
        goal = fleet.edge.plans[last].goal
        assert goal is not None and goal.goal_id == "client-1"
    finally:
        fleet.close()


def test_a_first_task_waits_for_the_robots_first_pose(tmp_path: Path) -> None:
    """A robot whose token came but no pose yet gets no task: its route would start where it stands, and
    the goal would only wait for the pose (counted as goal-to-route latency). r5 runs no agent here: its
    token is the probe's."""
    shutil.copy(DATA / "crossing.map", tmp_path / "crossing.map")
    (tmp_path / "s.toml").write_text(SCENARIO)
    fleet = MemFleet(load_scenario(tmp_path / "s.toml"), robots=ROBOTS[:5], tasks=True)
    try:
        token = fleet.probe.declare_token(Keys("demo").alive_robot("r5"))
        for _ in range(10):
            fleet.tick()
        assert "r5" in fleet.edge.plans and fleet.edge.registry.record("r5").alive
        assert _with_goals(fleet) == set(ROBOTS[:5])
        token.close()
    finally:
        fleet.close()


def test_new_goals_get_their_quick_routes_two_a_call_within_the_passs_budget(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With no time left in a pass's budget for goals, each pass answers one call's worth (two), the
    oldest goals first (ties by id); the others wait for the next passes (or a planning tick: none runs
    here)."""
    from edge_server.replanning import GOALS_A_CALL
    from edge_server.server import PlanningConfig

    fleet = _fleet(tmp_path, 0, planning=PlanningConfig(iterations=60, goals_budget_s=0.0))
    monkeypatch.setattr(fleet.edge.parts.replanner, "start", lambda now: None)  # no planning tick
    try:
        answered: list[list[str]] = []
        for _ in range(20):
            fleet.tick()
            got = sorted({r.robot_id for r in fleet.drain_routes()})
            if got:
                answered.append(got)
            if sum(map(len, answered)) == len(ROBOTS):
                break
        assert GOALS_A_CALL == 2
        assert answered == [ROBOTS[0:2], ROBOTS[2:4], ROBOTS[4:6]]  # all six goals came in one pass
    finally:
        fleet.close()


def test_a_goal_the_quick_planner_cannot_answer_is_left_to_the_tick_not_tried_every_pass(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from edge_server.planning import PlanFailure, PlanResult

    shutil.copy(DATA / "crossing.map", tmp_path / "crossing.map")
    (tmp_path / "s.toml").write_text(SCENARIO)
    fleet = MemFleet(load_scenario(tmp_path / "s.toml"), robots=ROBOTS[:1], tasks=True)
    replanner = fleet.edge.parts.replanner
    monkeypatch.setattr(replanner, "start", lambda now: None)  # no planning tick
    tried: list[int] = []

    def failing(world: object, problems: list[object], **_: object) -> list[PlanResult]:
        tried.append(len(problems))
        return [PlanResult.failed(PlanFailure.NO_PATH) for _ in problems]

    monkeypatch.setattr(replanner._repairer, "plan", failing)
    try:
        for _ in range(10):
            fleet.tick()
        assert tried == [1]  # tried once for its goal, then left pending for the tick
        plan = fleet.edge.plans[ROBOTS[0]]
        assert plan.goal is not None and plan.pending is not None
    finally:
        fleet.close()


def test_goals_left_for_the_next_pass_are_not_taken_by_the_planning_tick(tmp_path: Path) -> None:
    """A goal the pass's budget left untried waits for the next pass's quick route: the planning tick
    that starts meanwhile does not take it (its route would come a tick later, seconds at 50 robots)."""
    from edge_server.server import PlanningConfig

    fleet = _fleet(tmp_path, 0, planning=PlanningConfig(iterations=60, goals_budget_s=0.0))
    try:
        for _ in range(10):
            fleet.tick()
        quick = fleet.edge.snapshot(fleet.now)["quick_batch"]
        assert (quick["count"], quick["mean"]) == (3, 2.0)  # all six goals answered at once, two a pass
    finally:
        fleet.close()
