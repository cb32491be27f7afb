"""No lost sightings (issue 7, part 2): reliable publishers keep their recent samples, reliable subscribers
get them as history and again after a cut, and the edge takes each sighting once.

In memory (the bus's caches, `MemoryTransport.set_link`, the edge's `SightingLedger`), over real Zenoh
sessions on loopback (a late subscriber, a link cut through `LinkEmulator`), and end to end with real
processes (the edge SIGKILLed while a robot keeps sighting, then restarted).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from edge_server.ledger import SightingLedger, SightingMark, held_after
from edge_server.server import EdgeServer, PlanningConfig
from shared.codec import decode_for_key, encode
from shared.maps.scenario import load_scenario
from shared.membus import MemoryBus, MemoryTransport
from shared.messages import Sightings
from shared.transport import Handle, Inbox, Received
from tests.support.fleet import KEYS
from tests.support.memfleet import MemFleet
from tests.support.paths import DATA

pytestmark = pytest.mark.timeout(90)

KEY = "edgefleet/t/robot/r1/sightings"
ALL = "edgefleet/t/robot/*/sightings"
TICK_NS = 50_000_000
S_NS = 1_000_000_000


def _payloads(inbox: Inbox[Received]) -> list[bytes]:
    return [r.payload for r in inbox.drain()]


# --- in memory ----------------------------------------------------------------------------------------


def test_memory_late_subscriber_gets_the_publishers_history() -> None:
    bus = MemoryBus()
    robot, edge = bus.transport(), bus.transport()
    pub = robot.reliable_publisher(KEY, history=5)
    for i in range(8):
        pub.put(bytes([i]))
    late: Inbox[Received] = Inbox()
    plain: Inbox[Received] = Inbox()
    edge.subscribe_reliable(ALL, late)
    edge.subscribe(ALL, plain)
    assert _payloads(late) == [bytes([i]) for i in range(3, 8)]  # the last 5, in order
    pub.put(b"live")
    assert _payloads(late) == [b"live"]
    assert _payloads(plain) == [b"live"]  # a plain subscriber sees live samples only

    no_history: Inbox[Received] = Inbox()
    edge.subscribe_reliable(ALL, no_history, history=False)
    assert _payloads(no_history) == []
    with pytest.raises(ValueError):
        robot.reliable_publisher(KEY, history=0)


def test_memory_a_cut_link_is_recovered_once_in_order() -> None:
    bus = MemoryBus()
    robot, edge = bus.transport(), bus.transport()
    got: Inbox[Received] = Inbox()
    plain: Inbox[Received] = Inbox()
    edge.subscribe_reliable(ALL, got)
    edge.subscribe(ALL, plain)
    pub = robot.reliable_publisher(KEY, history=16)
    pub.put(b"0")
    robot.set_link(False)
    for i in range(1, 4):
        pub.put(str(i).encode())
    assert _payloads(got) == [b"0"]
    robot.set_link(True)
    pub.put(b"4")
    assert _payloads(got) == [b"1", b"2", b"3", b"4"]
    assert _payloads(plain) == [b"0", b"4"]  # a plain subscriber lost what was put during the cut

    edge.set_link(False)  # the edge's own link this time
    pub.put(b"5")
    edge.set_link(True)
    assert _payloads(got) == [b"5"]


def test_ledger_takes_each_sighting_once_and_tracks_gaps() -> None:
    ledger = SightingLedger(window=8, late_after_s=1.0)
    fresh = 10_000_000
    assert ledger.admit("r1", 1, 100, age_ns=fresh)
    assert not ledger.admit("r1", 1, 100, age_ns=fresh)  # a copy
    assert ledger.admit("r1", 3, 300, age_ns=fresh)
    assert ledger.snapshot()["r1"]["missing"] == 1
    assert ledger.admit("r1", 2, 200, age_ns=5 * S_NS)  # late: recovered
    row = ledger.snapshot()["r1"]
    assert (row["contiguous_seq"], row["highest_seq"], row["missing"]) == (3, 3, 0)
    assert (ledger.duplicate, ledger.recovered, row["integrated"]) == (1, 1, 3)
    assert not ledger.admit("r1", 2, 200, age_ns=fresh)

    # a restarted robot counts from 1 again, with newer stamps: not copies
    assert ledger.admit("r1", 1, 1000, age_ns=fresh)
    row = ledger.snapshot()["r1"]
    assert (row["restarts"], row["first_seq"], row["contiguous_seq"], row["integrated"]) == (1, 1, 1, 4)

    # a gap older than the window is given up
    assert ledger.admit("r1", 20, 2000, age_ns=fresh)
    row = ledger.snapshot()["r1"]
    assert row["contiguous_seq"] == 12 and row["lost"] == 11 and row["missing"] == 7

    # a restarted edge that saved its marks refuses the replayed history it already holds
    again = SightingLedger()
    again.restore({"r1": SightingMark(1, 5, 500)})
    assert not again.admit("r1", 5, 500, age_ns=fresh)
    assert again.admit("r1", 6, 600, age_ns=fresh)


def test_ledger_marks_round_trip_exactly_what_was_held() -> None:
    fresh = 10_000_000
    ledger = SightingLedger(window=64)
    for seq in (3, 4, 5, 8, 9, 12):  # began at 3; gaps 6-7 and 10-11
        assert ledger.admit("r1", seq, seq * 100, age_ns=fresh)
    assert ledger.admit("r1", 1, 100, age_ns=fresh)  # a backfill under the floor, not adjacent to it
    marks = ledger.marks()
    assert marks["r1"] == SightingMark(3, 5, 1200, [8, 9, 12], [1])
    again = SightingLedger(window=64)
    again.restore(marks)
    for seq in range(1, 13):
        held = seq in (1, 3, 4, 5, 8, 9, 12)
        assert again.admit("r1", seq, seq * 100, age_ns=fresh) is not held, seq
    row = again.snapshot()["r1"]
    assert (row["restored"], row["integrated"], row["duplicate"], row["missing"]) == (7, 5, 7, 0)
    assert (row["floor"], row["contiguous_seq"], row["first_seq"]) == (1, 12, 6)

    for bad in (
        SightingMark(0, 5, 1),  # floor below 1
        SightingMark(7, 5, 1),  # floor above the run
        SightingMark(1, 5, 1, above=[6]),  # adjacent: the run would have taken it
        SightingMark(1, 5, 1, above=[9, 9]),
        SightingMark(1, 5, 1, above=[5 + 64 + 1]),  # beyond the window
        SightingMark(4, 5, 1, below=[3]),  # adjacent to the floor
    ):
        with pytest.raises(ValueError, match="r1"):
            again.check({"r1": bad})
    assert again.snapshot()["r1"]["contiguous_seq"] == 12  # nothing changed


def test_ledger_asks_again_for_a_gap_that_stays_open_and_for_a_late_start() -> None:
    fresh = 10_000_000
    ledger = SightingLedger(grace_s=1.0, retry_s=2.0, max_fetches=3)
    t = 1_000 * S_NS
    ledger.restore({"r1": SightingMark(1, 4, 400)})
    assert ledger.admit("r1", 7, 700, age_ns=fresh)  # 5-6 never came (delivered after 7, dropped)
    assert ledger.repairs_due(t) == []  # the subscriber's own recovery gets its chance first
    assert ledger.repairs_due(t + S_NS // 2) == []
    assert ledger.repairs_due(t + S_NS) == [("r1", 7 - 5 + 1 + 16)]
    assert ledger.repairs_due(t + 2 * S_NS) == []  # retry_s apart
    assert ledger.repairs_due(t + 3 * S_NS) == [("r1", 19)]
    assert ledger.repairs_due(t + 5 * S_NS) == [("r1", 19)]
    assert ledger.repairs_due(t + 7 * S_NS) == []  # max_fetches for this gap: given up asking
    assert ledger.snapshot()["r1"]["gaps"] == [[5, 6]]
    assert ledger.admit("r1", 5, 500, age_ns=5 * S_NS) and ledger.admit("r1", 6, 600, age_ns=5 * S_NS)
    assert ledger.snapshot()["r1"]["missing"] == 0 and ledger.fetches == 3
    assert ledger.repairs_due(t + 9 * S_NS) == []  # closed: nothing to ask for; a restored floor of 1

    # a record that began above 1 (its first sample dropped on the way): one backfill, after the grace
    assert ledger.admit("r2", 2, 200, age_ns=fresh)
    assert ledger.repairs_due(t) == []
    assert ledger.repairs_due(t + S_NS) == [("r2", 2 + 16)]
    assert ledger.repairs_due(t + 10 * S_NS) == []  # once
    assert ledger.admit("r2", 1, 100, age_ns=fresh)
    assert ledger.snapshot()["r2"]["floor"] == 1


def test_ledger_given_up_seqs_are_never_held_not_even_after_a_restore() -> None:
    fresh = 10_000_000
    ledger = SightingLedger(window=8)
    for seq in (1, 2, *range(5, 13)):  # 3-4 missing; 12 - 8: the run moves to 4, giving 3-4 up
        ledger.admit("r1", seq, seq * 100, age_ns=fresh)
    row = ledger.snapshot()["r1"]
    assert (row["given_up"], row["given_up_count"], row["lost"], row["contiguous_seq"]) == (
        [[3, 4]],
        2,
        2,
        12,
    )
    assert held_after(row, 0, 12) == 10
    assert not ledger.admit("r1", 3, 300, age_ns=5 * S_NS)  # too late: refused, and not as a copy
    assert (ledger.snapshot()["r1"]["stale"], ledger.snapshot()["r1"]["duplicate"]) == (1, 0)
    again = SightingLedger(window=8)
    again.restore(ledger.marks())
    row = again.snapshot()["r1"]
    assert (row["restored"], held_after(row, 0, 12), row["given_up"]) == (10, 10, [[3, 4]])
    assert not again.admit("r1", 4, 400, age_ns=5 * S_NS) and again.snapshot()["r1"]["stale"] == 1
    with pytest.raises(ValueError, match="r1"):  # a given-up range outside the run
        again.check({"r1": SightingMark(1, 5, 1, given_up=[(4, 6)], given_up_count=3)})


def test_ledger_a_seq_0_is_taken_unchecked_and_keeps_the_marks_loadable() -> None:
    ledger = SightingLedger()
    assert ledger.admit("r1", 1, 100, age_ns=0)
    assert ledger.admit("r1", 0, 50, age_ns=0)  # robots count from 1: nothing to check it against
    assert ledger.snapshot()["r1"]["floor"] == 1
    SightingLedger().restore(ledger.marks())
    with pytest.raises(ValueError, match="r1"):
        ledger.check({"r1": SightingMark(3, 5, 1, below=[0])})


def test_ledger_tells_runs_apart_by_run_ns() -> None:
    fresh = 10_000_000
    ledger = SightingLedger(clock=lambda: 0)  # no time passes: a current run is never silent here
    for seq in range(1, 41):
        ledger.admit("r1", seq, 1_000 + seq, age_ns=fresh, run_ns=1_000)
    # restarted while the edge was away, and the first the edge hears of the new run is above 40
    assert ledger.admit("r1", 45, 9_045, age_ns=fresh, run_ns=9_000)
    row = ledger.snapshot()["r1"]
    assert (row["restarts"], row["floor"], row["run_ns"]) == (1, 45, 9_000)
    assert ledger.admit("r1", 3, 9_003, age_ns=fresh, run_ns=9_000)  # the new run's 3: not a copy
    assert ledger.admit("r1", 41, 1_041, age_ns=fresh, run_ns=1_000)  # a late one of the old run
    assert ledger.snapshot()["r1"]["old_run"] == 1 and ledger.snapshot()["r1"]["run_ns"] == 9_000
    assert not ledger.admit("r1", 45, 9_045, age_ns=fresh, run_ns=9_000)
    # rebooted with its clock stepped back: a smaller run_ns, and stamps below the old ones, still a new run
    assert ledger.admit("r1", 1, 500, age_ns=fresh, run_ns=400)
    row = ledger.snapshot()["r1"]
    assert (row["restarts"], row["floor"], row["run_ns"], row["old_run"]) == (2, 1, 400, 1)
    assert ledger.admit("r1", 46, 9_046, age_ns=fresh, run_ns=9_000)  # late, of the run before
    assert ledger.snapshot()["r1"]["old_run"] == 2 and ledger.snapshot()["r1"]["run_ns"] == 400
    # a late sighting of a run this edge never saw (it began before this edge did): not a restart
    assert ledger.admit("r1", 7, 100, age_ns=5 * S_NS, run_ns=77)
    row = ledger.snapshot()["r1"]
    assert (row["run_ns"], row["restarts"], row["old_run"]) == (400, 2, 3)
    assert not ledger.admit("r1", 1, 500, age_ns=fresh, run_ns=400)  # the current run still checked
    assert ledger.marks()["r1"].earlier_runs == [1_000, 9_000, 77]
    for run in (78, 79):  # remembered: the last EARLIER_RUNS only
        ledger.admit("r1", 7, 100, age_ns=5 * S_NS, run_ns=run)
    assert ledger.marks()["r1"].earlier_runs == [9_000, 77, 78, 79]
    ledger.admit("r1", 48, 9_048, age_ns=fresh, run_ns=9_000)  # (so the restored edge below knows 9000)
    again = SightingLedger(clock=lambda: 0)  # a restarted edge remembers the runs too
    again.restore(ledger.marks())
    assert again.marks()["r1"].earlier_runs == [9_000, 77, 78, 79]
    assert again.admit("r1", 47, 9_047, age_ns=fresh, run_ns=9_000)
    assert again.snapshot()["r1"]["run_ns"] == 400 and again.snapshot()["r1"]["old_run"] == 1
    # a restart through runs unknown (0) keeps the runs seen, and never lists the current one
    mixed = SightingLedger(clock=lambda: 0)
    mixed.admit("r2", 5, 500, age_ns=fresh, run_ns=11)
    mixed.admit("r2", 1, 600, age_ns=fresh, run_ns=22)  # restart: earlier [11]
    mixed.admit("r2", 1, 700, age_ns=fresh)  # unknown run, newer stamp, lower seq: restart
    assert mixed.marks()["r2"].earlier_runs == [11, 22]
    mixed.admit("r2", 1, 800, age_ns=fresh, run_ns=33)  # the record's run is 0: the stamp rule
    assert mixed.marks()["r2"].earlier_runs == [11, 22] and mixed.snapshot()["r2"]["run_ns"] == 33


def test_ledger_a_known_run_never_restarts_on_a_lower_seq_with_a_newer_stamp() -> None:
    # a hostile peer copied the run and took seqs ahead of the robot's own (edgefleet chaos hostile-peer):
    # the robot's next sightings are copies of what is held, not a restart that would give everything up
    fresh = 10_000_000
    ledger = SightingLedger(clock=lambda: 0)
    for seq in range(1, 11):
        assert ledger.admit("r1", seq, 1_000 + seq, age_ns=fresh, run_ns=7)
    for seq in range(11, 311):  # the forgeries, stamped now
        assert ledger.admit("r1", seq, 5_000 + seq, age_ns=fresh, run_ns=7)
    assert not ledger.admit("r1", 11, 9_000, age_ns=fresh, run_ns=7)  # the robot's own 11: a copy
    row = ledger.snapshot()["r1"]
    assert (row["restarts"], row["lost"], row["duplicate"], row["floor"]) == (0, 0, 1, 1)
    assert ledger.admit("r1", 311, 9_311, age_ns=fresh, run_ns=7)


def test_ledger_keeps_a_record_per_run_so_a_run_first_met_late_is_still_de_duplicated() -> None:
    """A robot rebooted while the edge was down, its clock stepped back, and the first the restarted
    edge hears of the new run is its cache's replay: late, stamped before the old run's newest. That run
    is taken for an earlier one, but it has its own record: a second copy is refused. Once it sends a
    fresh sighting while the old run has sent none for `run_silence_s`, it is the current run, record and
    all; a late sighting of the old run then goes to the old run's record."""
    from edge_server.ledger import EARLIER_RUNS

    fresh, late = 10_000_000, 5 * S_NS
    clock = [0]
    saved = SightingLedger(clock=lambda: clock[0])
    for seq in range(1, 11):
        saved.admit("r1", seq, 50_000 + seq, age_ns=fresh, run_ns=7_000)  # run A, stamps up to 50,010
    edge = SightingLedger(clock=lambda: clock[0], run_silence_s=3.0)  # restarted from the state file
    edge.restore(saved.marks())
    for seq in range(1, 6):  # run B's history: late, and stamped before A's newest
        assert edge.admit("r1", seq, 20_000 + seq, age_ns=late, run_ns=600)
    assert not edge.admit("r1", 3, 20_003, age_ns=late, run_ns=600)  # a second copy: refused
    row = edge.snapshot()["r1"]
    assert (row["run_ns"], row["old_run"], row["duplicate"]) == (7_000, 5, 1)
    clock[0] += 2 * S_NS  # B's first live sighting 2 s after the restore: A may still be alive
    assert edge.admit("r1", 6, 20_006, age_ns=fresh, run_ns=600)
    assert edge.snapshot()["r1"]["run_ns"] == 7_000
    clock[0] += 2 * S_NS  # A silent for 4 s: B's next fresh sighting makes it current, with its record
    assert edge.admit("r1", 7, 20_007, age_ns=fresh, run_ns=600)
    row = edge.snapshot()["r1"]
    assert (row["run_ns"], row["restarts"], row["floor"], row["contiguous_seq"]) == (600, 1, 1, 7)
    assert not edge.admit("r1", 2, 20_002, age_ns=late, run_ns=600)  # still a copy
    assert edge.admit("r1", 11, 50_011, age_ns=late, run_ns=7_000)  # A's last one, late: into A's record
    assert not edge.admit("r1", 11, 50_011, age_ns=late, run_ns=7_000)
    assert not edge.admit("r1", 4, 50_004, age_ns=late, run_ns=7_000)  # held since the restore
    row = edge.snapshot()["r1"]
    assert (row["run_ns"], row["old_run"]) == (600, 7) and edge.marks()["r1"].earlier_runs == [7_000]
    # the old run's news does not hand the record back while the current run lives (a sighting at least
    # every 2 s: a robot's keepalive)
    clock[0] += 2 * S_NS
    assert edge.admit("r1", 12, 50_012, age_ns=fresh, run_ns=7_000)
    assert edge.snapshot()["r1"]["run_ns"] == 600
    # at most EARLIER_RUNS earlier records, the newest runs'
    for run in range(1, 2 * EARLIER_RUNS):
        clock[0] += 4 * S_NS
        edge.admit("r1", 1, 90_000 + run, age_ns=fresh, run_ns=run)
    mark = edge.marks()["r1"]
    assert len(mark.earlier) == len(mark.earlier_runs) == EARLIER_RUNS
    assert sorted(e.run_ns for e in mark.earlier) == sorted(mark.earlier_runs)


def test_ledger_counts_what_an_earlier_run_s_record_gives_up_as_lost() -> None:
    edge = SightingLedger(window=4, clock=lambda: 0)
    edge.admit("r1", 1, 100, age_ns=0, run_ns=7_000)
    assert edge.admit("r1", 1, 50, age_ns=5 * S_NS, run_ns=600)  # an earlier run, met late
    assert edge.admit("r1", 10, 60, age_ns=5 * S_NS, run_ns=600)  # 2..6 given up in its record
    assert edge.snapshot()["r1"]["lost"] == 5
    assert not edge.admit("r1", 3, 52, age_ns=5 * S_NS, run_ns=600)  # given up there: refused as stale
    assert edge.snapshot()["r1"]["stale"] == 1


def test_ledger_counts_a_gap_lost_once_when_its_run_stops_being_current_and_gives_it_up_later() -> None:
    edge = SightingLedger(window=8, clock=lambda: 0)
    for seq in (1, 2, 8):
        edge.admit("r1", seq, 100 + seq, age_ns=0, run_ns=7)
    edge.admit("r1", 1, 200, age_ns=0, run_ns=9)  # a restart: 3..7 of run 7 count as lost
    assert edge.snapshot()["r1"]["lost"] == 5
    assert edge.admit("r1", 20, 120, age_ns=5 * S_NS, run_ns=7)  # run 7's record gives up 3..7 and 9..12
    assert edge.snapshot()["r1"]["lost"] == 5 + 4


def test_ledger_a_run_made_current_by_a_refused_sighting_still_changes_what_is_saved() -> None:
    now = [0]
    edge = SightingLedger(clock=lambda: now[0])
    for seq in (1, 2, 3):
        edge.admit("r1", seq, 1_000 + seq, age_ns=0, run_ns=7)
    edge.admit("r1", 1, 500, age_ns=5 * S_NS, run_ns=6)  # run 6, met late
    taken = edge.taken
    now[0] += 4 * S_NS
    assert not edge.admit("r1", 1, 500, age_ns=0, run_ns=6)  # fresh, but a copy: refused, and current
    assert edge.marks()["r1"].run_ns == 6 and edge.taken != taken


def test_ledger_refuses_marks_that_list_a_run_twice_or_the_current_run_as_earlier() -> None:
    ok = SightingMark(1, 3, 100, run_ns=5, earlier_runs=[4], earlier=[SightingMark(1, 2, 50, run_ns=4)])
    SightingLedger().check({"r1": ok})
    for bad in (
        SightingMark(1, 3, 100, run_ns=5, earlier_runs=[4, 4], earlier=[SightingMark(1, 2, 50, run_ns=4)]),
        SightingMark(1, 3, 100, run_ns=5, earlier_runs=[5], earlier=[SightingMark(1, 2, 50, run_ns=5)]),
        SightingMark(1, 3, 100, run_ns=5, earlier_runs=[4], earlier=[SightingMark(1, 2, 50, run_ns=3)]),
    ):
        with pytest.raises(ValueError, match="r1"):
            SightingLedger().check({"r1": bad})


def test_the_edge_s_sightings_ledger_runs_on_the_edge_s_clock() -> None:
    """Its silence rule and its repairs share the server's clock (simulated time in the fleet tests)."""
    now = [5 * S_NS]
    edge = EdgeServer(MemoryBus().transport(), load_scenario(DATA / "crossing.toml"), clock_ns=lambda: now[0])
    try:
        assert edge.sightings.clock() == 5 * S_NS
        now[0] += S_NS
        assert edge.sightings.clock() == 6 * S_NS
    finally:
        edge.stop()


def test_ledger_a_new_gap_gets_its_own_grace_and_tries() -> None:
    fresh = 10_000_000
    ledger = SightingLedger(grace_s=1.0, retry_s=2.0, max_fetches=1)
    t = 1_000 * S_NS
    for seq in (1, 2, 4):
        ledger.admit("r1", seq, seq, age_ns=fresh)
    assert ledger.repairs_due(t) == []
    assert [r for r, _ in ledger.repairs_due(t + S_NS)] == ["r1"]
    assert ledger.repairs_due(t + 4 * S_NS) == []  # 3 stays missing: its one try is spent
    ledger.admit("r1", 7, 7, age_ns=fresh)  # a new gap, 5-6
    assert ledger.repairs_due(t + 4 * S_NS) == []  # not at once: its own grace
    assert [r for r, _ in ledger.repairs_due(t + 5 * S_NS)] == ["r1"]


def test_ledger_backfills_only_what_a_cache_can_still_hold_and_spreads_the_fetches() -> None:
    ledger = SightingLedger(grace_s=0.0, cache_depth=256, max_fetches_per_call=3)
    for i in range(10):  # a fresh edge beside long-running robots: history from seq 700 up
        for seq in range(700, 957):
            ledger.admit(f"old{i}", seq, seq, age_ns=S_NS)
    for i in range(5):  # robots whose first sighting (seq 1) was dropped on the way
        ledger.admit(f"young{i}", 2, 2, age_ns=0)
    t = 1_000 * S_NS
    assert ledger.repairs_due(t) == []  # the grace starts at the first look
    due = ledger.repairs_due(t + 1) + ledger.repairs_due(t + 2) + ledger.repairs_due(t + 3)
    assert sorted(due) == [(f"young{i}", 2 + 16) for i in range(5)]  # 3, then 2; none of the old
    assert ledger.repairs_due(t + 4) == []


def test_held_after_counts_what_the_row_holds_in_a_range() -> None:
    fresh = 10_000_000
    ledger = SightingLedger()
    ledger.restore({"r1": SightingMark(1, 4, 400)})
    for seq in (7, 8, 10):
        ledger.admit("r1", seq, seq * 100, age_ns=fresh)
    row = ledger.snapshot()["r1"]
    assert row["gaps"] == [[5, 6], [9, 9]]
    assert held_after(row, 0, 10) == 7  # 1-4 restored, 7, 8, 10
    assert held_after(row, 4, 10) == 3
    assert held_after(row, 4, 12) == 3  # 11 and 12: never arrived
    assert held_after(row, 2, 4) == 2
    assert held_after(row, 10, 10) == 0
    ledger.admit("r2", 5, 500, age_ns=fresh)  # began at 5: 1-4 unknown count as not held
    assert held_after(ledger.snapshot()["r2"], 0, 5) == 1


class _Rig(MemFleet):
    """Robot a and the crossing scenario's edge on the in-memory bus, on a fake clock near the wall
    clock."""

    def __init__(self, *, state_path: Path | None = None) -> None:
        super().__init__(
            load_scenario(DATA / "crossing.toml"),
            robots=["a"],
            start_ns=time.time_ns(),
            seed=1,
            planning=PlanningConfig(iterations=30),
            tasks=False,
            state_path=state_path,
        )
        self.agent = self.agents["a"]
        self.robot_transport = self.agent_transports["a"]

    def row(self) -> dict[str, int]:
        return dict(self.edge.snapshot(self.now)["sightings"]["a"])


@pytest.fixture
def rig() -> Iterator[_Rig]:
    r = _Rig()
    yield r
    r.close()


def test_memory_edge_drops_duplicate_sightings(rig: _Rig) -> None:
    rig.step(1.0)
    before = rig.row()
    scans = rig.edge.fusion.scans_integrated
    x, y, _ = rig.agent.robot.pose
    copy = Sightings(
        "a", before["highest_seq"], rig.now - S_NS, x, y, hits=[(x + 2.0, y)], run_ns=rig.agent.run_ns
    )
    rig.probe.put(KEYS.sightings("a"), encode(copy))  # the seq the edge already took
    rig.edge.step()
    snap = rig.edge.snapshot(rig.now)
    assert snap["sightings_duplicate"] == 1
    assert snap["sightings"]["a"]["integrated"] == before["integrated"]
    assert rig.edge.fusion.scans_integrated == scans


def test_memory_sightings_made_while_the_link_is_down_reach_the_edge(rig: _Rig) -> None:
    rig.step(1.0)
    assert rig.row()["integrated"] >= 1
    rig.robot_transport.set_link(False)
    cut_from = rig.agent.evidence.seq
    rig.step(6.0)  # the robot keeps sighting (its keep-alive free space at least)
    made = rig.agent.evidence.seq - cut_from
    assert made >= 2
    assert rig.row()["highest_seq"] == cut_from  # nothing got through
    rig.robot_transport.set_link(True)
    rig.step(0.2)
    row = rig.row()
    assert row["contiguous_seq"] == row["highest_seq"] == rig.agent.evidence.seq
    assert (row["missing"], row["duplicate"], row["first_seq"]) == (0, 0, 1)
    assert row["integrated"] == rig.agent.evidence.seq

    # a restarted edge (a new subscriber) gets the history: all of it, each sighting once
    rig.edge.stop()
    rig.replace_edge(EdgeServer(rig.bus.transport(), rig.scenario, rig.edge.cfg, clock_ns=lambda: rig.now))
    rig.step(0.1)
    row = rig.row()
    assert row["first_seq"] == 1 and row["contiguous_seq"] == rig.agent.evidence.seq
    assert rig.edge.snapshot(rig.now)["fleet"]["discovered_obstacles"] >= 1  # the crate, from history


class _DroppingInbox(Inbox[Received]):
    """Forwards to `inbox`, except the first copy of each sighting seq in `drop`: what zenoh-ext's
    subscriber does to samples it receives after a newer one (edge_server.ledger)."""

    def __init__(self, inbox: Inbox[Received], drop: set[int]) -> None:
        super().__init__()
        self.inbox, self.drop = inbox, drop

    def push(self, item: Received) -> None:
        msg = decode_for_key(item.key, item.payload)
        if isinstance(msg, Sightings) and msg.seq in self.drop:
            self.drop.discard(msg.seq)
            return
        self.inbox.push(item)


class _DroppingTransport(MemoryTransport):
    def __init__(self, bus: MemoryBus, drop: set[int]) -> None:
        super().__init__(bus)
        self.drop = drop

    def subscribe_reliable(
        self, key_expr: str, inbox: Inbox[Received], *, history: bool = True, recovery: bool = True
    ) -> Handle:
        wrapped = _DroppingInbox(inbox, self.drop)
        return super().subscribe_reliable(key_expr, wrapped, history=history, recovery=recovery)


@pytest.mark.parametrize("repairs", [True, False])
def test_memory_restarted_edge_resumes_its_marks_and_repairs_what_its_subscriber_dropped(
    tmp_path: Path, repairs: bool
) -> None:
    rig = _Rig(state_path=tmp_path / "state.bin")
    try:
        rig.step(5.0)
        saved = rig.agent.evidence.seq
        assert rig.row()["contiguous_seq"] == saved >= 2
        rig.edge.stop()  # saves the state: the map and the marks of seqs 1..saved
        for _ in range(160):  # 8 s with no edge: the robot keeps sighting into its cache
            rig.now += TICK_NS
            rig.agent.tick(rig.now)
        made = rig.agent.evidence.seq
        assert made >= saved + 3
        dropped = {saved + 1, saved + 2}
        cfg = rig.edge.cfg
        cfg = replace(cfg, periods=replace(cfg.periods, repair_s=0.25 if repairs else 1e6))
        rig.replace_edge(
            EdgeServer(_DroppingTransport(rig.bus, set(dropped)), rig.scenario, cfg, clock_ns=lambda: rig.now)
        )
        rig.step(0.1)
        row = rig.row()
        assert (row["restored"], row["first_seq"], row["duplicate"]) == (saved, saved + 1, saved)
        assert row["gaps"] == [[saved + 1, saved + 2]]
        rig.step(2.0)
        row = rig.row()
        if not repairs:
            assert row["missing"] == 2 and row["fetches"] == 0
            return
        assert (row["missing"], row["fetches"]) == (0, 1)
        assert row["contiguous_seq"] == rig.agent.evidence.seq
        # each sighting once: the restored ones are refused again, the repaired ones are fused once
        assert row["integrated"] == rig.agent.evidence.seq - saved == rig.edge.fusion.scans_integrated
    finally:
        rig.close()


# --- real Zenoh sessions --------------------------------------------------------------------------------


# --- end to end -----------------------------------------------------------------------------------------
