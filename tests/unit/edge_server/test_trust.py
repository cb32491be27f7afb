"""The edge's plausibility checks as pure logic (edge_server.trust, shared.seqrun): sequence numbers that
cannot jump ahead or switch runs while a run lives, and evidence that must come from a present robot,
near where it was, within its sensor's reach and its rate."""

from __future__ import annotations

import pytest

from edge_server.registry import FleetRegistry
from edge_server.trust import REFUSALS, EvidenceGate, Held, TrustConfig
from shared.messages import Pose, Sightings, Status
from shared.seqrun import SeqLimits, admit_seq

S = 1_000_000_000
T0 = 1_000 * S
RUN = 77


def _pose(seq: int, stamp_ns: int, x: float = 10.0, y: float = 5.0, *, run_ns: int = RUN) -> Pose:
    return Pose("r1", seq, stamp_ns, x, y, 0.0, speed_mps=0.5, run_ns=run_ns)


def _sight(
    seq: int,
    stamp_ns: int,
    origin: tuple[float, float] = (10.0, 5.0),
    hits: list[tuple[float, float]] | None = None,
    *,
    robot_id: str = "r1",
    run_ns: int = RUN,
) -> Sightings:
    ox, oy = origin
    return Sightings(robot_id, seq, stamp_ns, ox, oy, hits=hits or [(ox + 2.0, oy)], run_ns=run_ns)


# ---- sequence numbers ------------------------------------------------------------------------------------


def test_a_seq_far_ahead_is_refused_and_does_not_lock_the_real_ones_out() -> None:
    limits = SeqLimits(max_rate_hz=100.0, slack=50, run_silence_s=3.0)
    run, why = admit_seq(None, 1, RUN, T0, limits)
    assert why is None
    run, why = admit_seq(run, 2**62, RUN, T0 + S // 10, limits)
    assert why == "seq_jump"
    run, why = admit_seq(run, 2, RUN, T0 + S // 10, limits)
    assert why is None and run.last_seq == 2  # the real next one is taken
    # what the rate allows grows with the time since the newest seq taken: 10 s at 100 Hz plus the slack
    assert admit_seq(run, 2 + 1000 + 50, RUN, T0 + 10 * S + S // 10, limits)[1] is None
    assert admit_seq(run, 1052 + 200, RUN, T0 + 10 * S + S // 10, limits)[1] == "seq_jump"


def test_a_long_run_does_not_widen_the_window_for_one_message() -> None:
    limits = SeqLimits(max_rate_hz=100.0, slack=50, run_silence_s=3.0)
    run, _ = admit_seq(None, 1, RUN, T0, limits)
    for k in range(1, 6001):  # ten minutes at 10 Hz
        run, why = admit_seq(run, 1 + k, RUN, T0 + k * S // 10, limits)
        assert why is None
    now = T0 + 600 * S + S // 10
    assert admit_seq(run, run.last_seq + 60, RUN, now, limits)[1] is None  # 0.1 s at 100 Hz, plus 50
    assert admit_seq(run, run.last_seq + 70, RUN, now, limits)[1] == "seq_jump"  # not 600 s of allowance


def test_a_forged_seq_that_got_through_shuts_the_real_ones_out_for_run_silence_s_at_most() -> None:
    limits = SeqLimits(max_rate_hz=100.0, slack=50, run_silence_s=3.0)
    run, _ = admit_seq(None, 10, RUN, T0, limits)
    run, why = admit_seq(run, 55, RUN, T0 + 1, limits)  # a forgery within the slack: taken
    assert why is None
    t = T0
    refused = 0
    seq = 10
    while True:  # the robot's own, at 10 Hz
        t += S // 10
        seq += 1
        run, why = admit_seq(run, seq, RUN, t, limits)
        if why is None:
            break
        assert why == "old"
        refused += 1
    assert seq < 55 and refused <= 30  # back on the robot's own seqs after 3 s, before it reached 55


def test_another_run_is_refused_while_the_current_one_lives_and_taken_once_it_is_silent() -> None:
    limits = SeqLimits(run_silence_s=3.0)
    run, _ = admit_seq(None, 5, RUN, T0, limits)
    run, why = admit_seq(run, 1, RUN + 1, T0 + S, limits)
    assert why == "other_run" and run.run_ns == RUN
    run, why = admit_seq(run, 2, RUN + 1, T0 + 4 * S, limits)  # the current run fell silent: a restart
    assert why is None and run.run_ns == RUN + 1 and run.first_seq == 2


def test_ordered_and_unordered_streams() -> None:
    limits = SeqLimits()
    run, _ = admit_seq(None, 10, RUN, T0, limits)
    assert admit_seq(run, 10, RUN, T0, limits)[1] == "old"
    assert admit_seq(run, 9, RUN, T0, limits, ordered=False)[1] is None  # the ledger keeps that order


def test_the_registry_refuses_jumps_and_other_runs_and_starts_over_with_presence() -> None:
    reg = FleetRegistry()
    reg.on_presence("r1", True, T0)
    assert reg.on_pose(_pose(1, T0), T0)
    verdict = reg.on_pose(_pose(2**63 - 1, T0), T0 + 1)
    assert not verdict and verdict.refusal == "seq_jump"
    assert reg.on_pose(_pose(2, T0), T0 + 2)  # not locked out
    assert reg.on_pose(_pose(3, T0, run_ns=999), T0 + 3).refusal == "other_run"
    status = Status("r1", 2**62, T0, "idle", run_ns=RUN)
    assert reg.on_status(status, T0).refusal is None  # a status run starts at its first seq...
    assert reg.on_status(Status("r1", 1, T0, "idle", run_ns=RUN), T0 + 1).refusal == "old"
    reg.on_presence("r1", False, T0 + 5)
    reg.on_presence("r1", True, T0 + 6)  # ... and every run starts over with the robot's token
    assert reg.on_status(Status("r1", 1, T0, "idle", run_ns=5), T0 + 7)
    assert reg.on_pose(_pose(1, T0, run_ns=5), T0 + 8)
    assert reg.peek("r1") is not None and reg.peek("r1").poses_rejected == 2  # type: ignore[union-attr]


# ---- evidence --------------------------------------------------------------------------------------------


@pytest.fixture
def gate() -> EvidenceGate:
    g = EvidenceGate(TrustConfig(max_speed_mps=1.0, origin_margin_m=1.0, sensor_range_m=5.0))
    g.on_pose(_pose(1, T0))
    return g


def test_evidence_from_where_the_robot_is_counts(gate: EvidenceGate) -> None:
    assert gate.check(_sight(1, T0 + S // 10), present=True, now_ns=T0) is None
    # a sighting 2 s after the pose may be up to 1 m/s x 2 s + 1 m away
    assert gate.check(_sight(2, T0 + 2 * S, origin=(12.9, 5.0)), present=True, now_ns=T0) is None


def test_evidence_from_a_robot_that_is_absent_or_unknown_is_refused(gate: EvidenceGate) -> None:
    assert gate.check(_sight(1, T0), present=False, now_ns=T0) == "not_present"
    assert gate.check(_sight(1, T0, robot_id="ghost"), present=True, now_ns=T0) == "unregistered"


def test_evidence_from_far_off_or_beyond_the_sensor_is_refused(gate: EvidenceGate) -> None:
    assert gate.check(_sight(1, T0, origin=(30.0, 5.0)), present=True, now_ns=T0) == "origin_far"
    far_hit = _sight(1, T0, hits=[(12.0, 5.0), (10.0, 11.0)])  # 6 m from the origin: beyond 5 + 0.5
    assert gate.check(far_hit, present=True, now_ns=T0) == "beyond_range"
    free = Sightings("r1", 1, T0, 10.0, 5.0, free_ends=[(10.0, 15.0)], run_ns=RUN)
    assert gate.check(free, present=True, now_ns=T0) == "beyond_range"  # free space is evidence too


def test_evidence_is_checked_against_the_pose_nearest_in_time(gate: EvidenceGate) -> None:
    for k in range(1, 21):  # the robot drives east at 0.5 m/s, a pose every 0.5 s
        gate.on_pose(_pose(1 + k, T0 + k * S // 2, x=10.0 + 0.25 * k))
    assert gate.check(_sight(1, T0 + 2 * S, origin=(11.0, 5.0)), present=True, now_ns=T0) is None
    # where it was at the start is too far from where it was 10 s later
    assert gate.check(_sight(2, T0 + 10 * S, origin=(10.0, 5.0)), present=True, now_ns=T0) == "origin_far"


def test_the_track_keeps_poses_half_a_second_apart_at_any_pose_rate() -> None:
    gate = EvidenceGate(TrustConfig(max_speed_mps=1.0, origin_margin_m=1.0))
    for k in range(600):  # a minute at 10 Hz, driving east at 0.5 m/s
        gate.on_pose(_pose(1 + k, T0 + k * S // 10, x=10.0 + 0.05 * k))
    # where it was 50 s ago (x = 15), not where it is now (x = 39.95)
    assert gate.check(_sight(1, T0 + 10 * S, origin=(15.0, 5.0)), present=True, now_ns=T0) is None
    assert gate.check(_sight(2, T0 + 10 * S, origin=(39.0, 5.0)), present=True, now_ns=T0) == "origin_far"


def test_a_claimed_speed_does_not_widen_the_origin_check() -> None:
    gate = EvidenceGate(TrustConfig(max_speed_mps=1.0, origin_margin_m=1.0))
    gate.on_pose(Pose("r1", 1, T0, 10.0, 5.0, 0.0, speed_mps=1e300, run_ns=RUN))
    assert gate.check(_sight(1, T0 + S, origin=(30.0, 5.0)), present=True, now_ns=T0) == "origin_far"


def test_evidence_older_than_the_track_is_refused() -> None:
    gate = EvidenceGate(TrustConfig(track_s=120.0))
    for k in range(300):  # 150 s of poses at 2 Hz: the track holds the last 120 s
        gate.on_pose(_pose(1 + k, T0 + k * S // 2))
    # up to track_s before its oldest pose (T0 + 30 s) is checked against that pose; older is refused
    assert gate.check(_sight(1, T0 - 80 * S), present=True, now_ns=T0) is None
    assert gate.check(_sight(2, T0 - 100 * S), present=True, now_ns=T0) == "too_old"


def test_a_flood_is_rate_limited_and_a_history_replay_fits() -> None:
    cfg = TrustConfig(sightings_rate_hz=10.0, sightings_burst=300)
    gate = EvidenceGate(cfg)
    gate.on_pose(_pose(1, T0))
    taken = 0
    for seq in range(1, 1001):
        if gate.check(_sight(seq, T0), present=True, now_ns=T0) is None:
            gate.took("r1")
            taken += 1
    assert taken == 300  # a replay of a robot's whole cache (256) fits the burst
    assert gate.check(_sight(301, T0), present=True, now_ns=T0) == "rate_limited"
    assert gate.check(_sight(301, T0), present=True, now_ns=T0 + S) is None  # 10 more a second


def test_a_refused_duplicate_costs_no_token() -> None:
    gate = EvidenceGate(TrustConfig(sightings_rate_hz=0.0, sightings_burst=1))
    gate.on_pose(_pose(1, T0))
    for _ in range(5):  # checked, but the ledger refused them (copies): `took` is not called
        assert gate.check(_sight(1, T0), present=True, now_ns=T0) is None
    gate.took("r1")
    assert gate.check(_sight(2, T0), present=True, now_ns=T0) == "rate_limited"


def test_refused_evidence_costs_a_token_so_a_flood_of_it_meets_the_rate_limit() -> None:
    """A flood whose seqs run far ahead: once a refilled token lets one through to the seq check, the
    refusal spends it; without that, every later message would reach the seq check (and none would be
    counted as rate-limited)."""
    gate = EvidenceGate(TrustConfig(sightings_rate_hz=10.0, sightings_burst=2))
    gate.on_pose(_pose(1, T0))
    for seq in (1, 2):
        assert gate.check(_sight(seq, T0), present=True, now_ns=T0) is None
        gate.took("r1")
    later = T0 + S // 10  # one token refilled
    assert gate.check(_sight(10**12, T0), present=True, now_ns=later) == "seq_jump"
    assert gate.check(_sight(10**12 + 1, T0), present=True, now_ns=later) == "rate_limited"
    assert gate.check(_sight(3, T0, origin=(40.0, 5.0)), present=True, now_ns=later) == "rate_limited"
    far = T0 + 3 * S // 10
    assert gate.check(_sight(3, T0, origin=(40.0, 5.0)), present=True, now_ns=far) == "origin_far"
    assert gate.check(_sight(3, T0), present=True, now_ns=far) is None  # the second refilled token


def test_a_sightings_seq_far_ahead_is_refused(gate: EvidenceGate) -> None:
    assert gate.check(_sight(1, T0), present=True, now_ns=T0) is None
    assert gate.check(_sight(10**12, T0), present=True, now_ns=T0) == "seq_jump"
    assert gate.check(_sight(2, T0), present=True, now_ns=T0) is None


def test_sightings_wait_for_their_robot_for_hold_s_and_no_longer() -> None:
    gate = EvidenceGate(TrustConfig(hold_s=2.0, max_held=2))
    held = Held(_sight(1, T0), T0, T0)
    assert gate.waits("unregistered", held, T0 + S)
    assert not gate.waits("unregistered", held, T0 + 2 * S)
    assert not gate.waits("origin_far", held, T0)  # only a robot not known yet is waited for
    assert gate.hold(held) is None and gate.hold(held) is None
    assert gate.hold(held) is held  # over max_held: the oldest is pushed out
    assert len(gate.release()) == 2 and gate.waiting() == 0


def test_forget_starts_a_robot_over(gate: EvidenceGate) -> None:
    gate.forget("r1")
    assert gate.check(_sight(1, T0), present=True, now_ns=T0) == "unregistered"
    assert "r1" not in gate.robots()


def test_every_refusal_has_a_reason_in_the_list() -> None:
    assert {"seq_jump", "other_run", "not_present", "unregistered", "origin_far", "beyond_range"} <= REFUSALS
    with pytest.raises(ValueError, match="max_speed_mps"):
        TrustConfig(max_speed_mps=float("nan"))
