"""The other robots a robot knows of (robot_agent.others): views, poses, staleness, reach."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.others import FleetSnapshot, OtherRobot, OtherRobots

SECOND_NS = 1_000_000_000


def _view(*robots: tuple[str, float, float, float]) -> FleetSnapshot:
    return FleetSnapshot.of(list(robots))


def test_a_view_gives_every_robot_but_the_own_one() -> None:
    others = OtherRobots("r1", max_age_ns=SECOND_NS)
    others.take_view(_view(("r1", 0.0, 0.0, 0.25), ("r2", 3.0, 4.0, 0.3), ("r3", 9.0, 0.0, 0.25)), 10)
    assert list(others) == ["r2", "r3"] and "r1" not in others and len(others) == 2
    assert others["r2"] == OtherRobot(3.0, 4.0, 0.3, 10)
    assert others.rows(10).tolist() == [[3.0, 4.0, 0.3], [9.0, 0.0, 0.25]]


def test_a_robot_missing_from_a_newer_view_stays_until_it_is_stale() -> None:
    others = OtherRobots("r1", max_age_ns=SECOND_NS)
    others.take_view(_view(("r2", 3.0, 4.0, 0.3), ("r3", 9.0, 0.0, 0.25)), 0)
    others.take_view(_view(("r3", 8.0, 0.0, 0.25)), SECOND_NS // 2)
    assert others["r2"] == OtherRobot(3.0, 4.0, 0.3, 0)  # kept, with its old news
    assert others["r3"] == OtherRobot(8.0, 0.0, 0.25, SECOND_NS // 2)
    assert len(others.rows(SECOND_NS)) == 2  # exactly max_age old: still known
    assert list(others.rows(SECOND_NS + 1)) and list(others) == ["r3"]  # r2 forgotten
    assert len(others.rows(2 * SECOND_NS)) == 0


def test_poses_update_in_place_and_add_new_robots() -> None:
    others = OtherRobots("r1", max_age_ns=SECOND_NS)
    others.take_poses({"r2": (1.0, 1.0, 0.25), "r1": (5.0, 5.0, 0.25)}, 0)
    others.take_poses({"r3": (2.0, 2.0, 0.4), "r2": (1.5, 1.0, 0.25)}, 100)
    assert list(others) == ["r2", "r3"]
    assert others["r2"] == OtherRobot(1.5, 1.0, 0.25, 100)
    assert others["r3"].radius_m == 0.4
    others.take_poses({}, 200)  # no news changes nothing
    assert len(others) == 2


def test_within_picks_the_footprints_in_reach() -> None:
    others = OtherRobots("r1", max_age_ns=SECOND_NS)
    others.take_view(_view(("r2", 5.2, 0.0, 0.25), ("r3", 5.3, 0.0, 0.25), ("r4", 0.0, -2.0, 0.5)), 0)
    # reach 5 m: r2's disc comes within 4.95 m, r3's only within 5.05 m
    assert others.within(0.0, 0.0, 5.0, 0).tolist() == [[5.2, 0.0, 0.25], [0.0, -2.0, 0.5]]
    assert others.within(0.0, 0.0, 1.0, 0).tolist() == []
    assert others.within(0.0, 0.0, 1.0, 2 * SECOND_NS).shape == (0, 3)  # all stale


def test_a_repeated_id_in_a_view_keeps_its_last_entry() -> None:
    view = _view(("r2", 1.0, 1.0, 0.25), ("r3", 2.0, 2.0, 0.25), ("r2", 7.0, 7.0, 0.25))
    assert view.ids == ("r3", "r2") and view.xyr.tolist() == [[2.0, 2.0, 0.25], [7.0, 7.0, 0.25]]
    with pytest.raises(ValueError):
        view.xyr[0, 0] = 0.0  # read-only: every agent of a process shares it


def test_an_empty_view_and_no_robots() -> None:
    others = OtherRobots("r1", max_age_ns=SECOND_NS)
    assert others.within(0.0, 0.0, 5.0, 0).shape == (0, 3)
    others.take_view(_view(), 0)
    assert len(others) == 0
    others.take_view(_view(("r1", 0.0, 0.0, 0.25)), 0)
    assert len(others) == 0 and np.array_equal(others.rows(0), np.zeros((0, 3)))


def test_a_robot_heard_of_by_its_pose_stays_when_the_same_views_come_again() -> None:
    """The next view with the same robots skips looking for left-out ones, unless a pose named one."""
    others = OtherRobots("r1", max_age_ns=SECOND_NS)
    robots = (("r1", 0.0, 0.0, 0.25), ("r2", 3.0, 4.0, 0.3))
    others.take_view(_view(*robots), 0)
    others.take_view(_view(*robots), 10)  # the same robots again: nothing to keep
    assert list(others) == ["r2"] and others["r2"].seen_ns == 10
    others.take_poses({"r5": (1.0, 1.0, 0.25)}, 20)  # a robot no view named
    others.take_view(_view(*robots), 30)
    assert list(others) == ["r2", "r5"] and others["r5"] == OtherRobot(1.0, 1.0, 0.25, 20)
    others.take_view(_view(*robots), 40)  # r5 still kept (it came from the last call's keep)
    assert list(others) == ["r2", "r5"]
    others.take_view(_view(*robots, ("r5", 2.0, 2.0, 0.25)), 50)
    others.take_view(_view(*robots), 60)  # r5 came from a view with other ids: looked for, and kept
    assert others["r5"] == OtherRobot(2.0, 2.0, 0.25, 50)
