"""The fleet registry: presence from tokens, ordered poses and statuses, events (edge_server.registry)."""

from __future__ import annotations

import pytest

from edge_server.registry import FleetRegistry, PresenceEvent
from shared.messages import Pose, Status


def _pose(robot_id: str = "r1", seq: int = 0, stamp_ns: int = 0, x_m: float = 1.0) -> Pose:
    return Pose(robot_id=robot_id, seq=seq, stamp_ns=stamp_ns, x_m=x_m, y_m=2.0, heading_rad=0.0)


def _status(robot_id: str = "r1", seq: int = 0) -> Status:
    return Status(robot_id=robot_id, seq=seq, stamp_ns=seq, mode="tracking")


def test_tokens_make_robots_appear_and_disappear_in_order() -> None:
    reg = FleetRegistry()
    reg.on_presence("r2", True, 10)
    reg.on_presence("r1", True, 20)
    reg.on_presence("r1", True, 25)  # a repeated sample changes nothing
    assert reg.alive_ids() == ["r1", "r2"]
    reg.on_presence("r2", False, 30)
    reg.on_presence("r2", False, 31)
    reg.on_presence("ghost", False, 32)  # never seen: ignored
    assert reg.alive_ids() == ["r1"]
    assert reg.drain_events() == [
        PresenceEvent("appeared", "r2", 10),
        PresenceEvent("appeared", "r1", 20),
        PresenceEvent("disappeared", "r2", 30),
    ]
    assert reg.drain_events() == []
    rec = reg.record("r2")
    assert not rec.alive and rec.appeared_ns == 10 and rec.disappeared_ns == 30
    assert reg.known_ids() == ["r1", "r2"]
    with pytest.raises(KeyError):
        reg.record("ghost")


def test_pose_and_status_are_kept_with_their_receive_time() -> None:
    reg = FleetRegistry()
    reg.on_presence("r1", True, 0)
    assert reg.on_pose(_pose(seq=1, stamp_ns=5), received_ns=7)
    assert reg.on_status(_status(seq=1), received_ns=8)
    rec = reg.record("r1")
    assert rec.alive and not rec.pending
    assert rec.pose == _pose(seq=1, stamp_ns=5) and rec.pose_received_ns == 7
    assert rec.status == _status(seq=1) and rec.status_received_ns == 8


def test_out_of_order_and_repeated_seqs_are_rejected_per_robot_and_kind() -> None:
    reg = FleetRegistry()
    reg.on_presence("r1", True, 0)
    reg.on_presence("r2", True, 0)
    assert reg.on_pose(_pose(seq=5, x_m=5.0), 1)
    assert not reg.on_pose(_pose(seq=4, x_m=4.0), 2)
    assert not reg.on_pose(_pose(seq=5, x_m=9.0), 3)
    assert reg.on_pose(_pose("r2", seq=1), 4)  # another robot has its own seq
    assert reg.on_status(_status(seq=1), 5)  # statuses are counted apart from poses
    assert not reg.on_status(_status(seq=1), 6)
    rec = reg.record("r1")
    assert rec.pose is not None and rec.pose.x_m == 5.0 and rec.pose_received_ns == 1
    assert rec.poses_rejected == 2 and rec.statuses_rejected == 1


def test_pose_before_the_token_is_pending_until_the_token_appears() -> None:
    reg = FleetRegistry()
    assert reg.on_pose(_pose("r3", seq=3), received_ns=1)
    rec = reg.record("r3")
    assert rec.pending and not rec.alive
    assert reg.alive_ids() == [] and reg.drain_events() == []
    reg.on_presence("r3", True, 2)
    rec = reg.record("r3")
    assert rec.alive and not rec.pending
    assert rec.pose == _pose("r3", seq=3)  # the pose it sent before its token is kept
    assert reg.drain_events() == [PresenceEvent("appeared", "r3", 2)]


def test_a_restarted_robot_counts_from_seq_zero_again() -> None:
    reg = FleetRegistry()
    reg.on_presence("r1", True, 0)
    assert reg.on_pose(_pose(seq=1000), 1)
    reg.on_presence("r1", False, 2)
    # The new process publishes before its token is seen: kept as pending.
    assert reg.on_pose(_pose(seq=0, x_m=7.0), 3)
    assert reg.record("r1").pending
    reg.on_presence("r1", True, 4)
    assert reg.on_pose(_pose(seq=1, x_m=8.0), 5)
    rec = reg.record("r1")
    assert rec.alive and rec.pose is not None and rec.pose.x_m == 8.0 and rec.appeared_ns == 4
    kinds = [e.kind for e in reg.drain_events()]
    assert kinds == ["appeared", "disappeared", "appeared"]


def test_pose_after_disappearance_does_not_revive_the_robot() -> None:
    reg = FleetRegistry()
    reg.on_presence("r1", True, 0)
    reg.on_presence("r1", False, 1)
    reg.drain_events()
    assert reg.on_pose(_pose(seq=9), 2)
    assert reg.alive_ids() == [] and reg.drain_events() == []


def test_records_are_copies() -> None:
    reg = FleetRegistry()
    reg.on_presence("r1", True, 0)
    rec = reg.record("r1")
    rec.alive = False
    assert reg.alive_ids() == ["r1"]
    assert reg.record("r1").alive


def test_peek_is_the_record_itself_and_none_for_strangers() -> None:
    reg = FleetRegistry()
    reg.on_presence("r1", True, 0)
    reg.on_pose(_pose("r1", 1, x_m=1.0), 10)
    assert reg.peek("r1") is reg.peek("r1")  # no copy per look
    assert reg.peek("r1") == reg.record("r1") and reg.peek("r1") is not reg.record("r1")
    reg.on_pose(_pose("r1", 2, x_m=5.0), 20)
    rec = reg.peek("r1")
    assert rec is not None and rec.pose is not None and rec.pose.x_m == 5.0
    assert reg.peek("r2") is None


def test_alive_positions_are_the_alive_robots_with_a_pose_by_id() -> None:
    reg = FleetRegistry()
    for rid in ("r3", "r1", "r2", "r4"):
        reg.on_presence(rid, True, 0)
    reg.on_pose(_pose("r3", 1, x_m=3.0), 10)
    reg.on_pose(_pose("r1", 1, x_m=1.0), 10)
    reg.on_pose(_pose("r4", 1, x_m=4.0), 10)
    reg.on_pose(_pose("r9", 1, x_m=9.0), 10)  # no token: pending, not alive
    reg.on_presence("r4", False, 20)
    assert reg.alive_positions() == [("r1", 1.0, 2.0), ("r3", 3.0, 2.0)]  # r2: no pose yet; r4 gone


def test_unknown_robots_beyond_the_bound_are_rejected_but_tokens_still_count() -> None:
    reg = FleetRegistry(max_records=2)
    assert reg.on_pose(_pose("a", seq=0), 0)
    assert reg.on_status(_status("b", seq=0), 0)
    assert not reg.on_pose(_pose("c", seq=0), 0)
    assert not reg.on_status(_status("c", seq=0), 0)
    assert reg.known_ids() == ["a", "b"]
    reg.on_presence("c", True, 1)
    assert reg.alive_ids() == ["c"]
    assert reg.on_pose(_pose("c", seq=0), 2)
    with pytest.raises(ValueError):
        FleetRegistry(max_records=0)
