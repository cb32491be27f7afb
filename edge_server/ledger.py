"""Which sightings of each robot the edge holds, by the robot's `Sightings.seq` (1, 2, ... within one run
of the robot process, `Sightings.run_ns`): the de-duplication behind "no lost sightings", the marks a
restarted edge resumes from, and the gaps it asks the robots' caches to fill again.

A robot's record (edge_server.ledger_record): every seq in [floor, contiguous_seq] is held but the
given-up ranges, and those in `above` (beyond a gap) and `below` (under the floor, brought by a
backfill). A second copy of a held seq is refused (`admit` False, counted in `duplicate`); one older than
`late_after_s` when it arrives (a replay after an outage or a link cut) is taken and counted in
`recovered`. A gap more than `window` seqs behind is given up (`lost`, its range kept: a late copy is
refused as `stale`, never counted as held). A `run_ns` other than the record's is a restarted robot,
whose seqs start again: its record starts over, and the one it replaces is kept as an earlier run's (at
most `EARLIER_RUNS` of them). A sighting of an earlier run, or of an unseen run that looks old (late, and
stamped before the newest one seen), is checked against that run's own record (made when the edge first
meets the run) and counted in `old_run` when taken. An earlier run becomes the current one again, record
and all, when it sends a fresh sighting while the current run has sent none for `run_silence_s` (longer
than a robot's 2 s keepalive, so a current run that lives is never silent that long): its first sightings
here were late (a robot rebooted while the edge was down, whose clock stepped back, first heard of by its
cache's replay). Runs are told apart, never ordered by value: a rebooted robot's clock may have stepped
back. Where either side's run is unknown (0), a seq at or below those seen with a stamp newer than every
one seen is taken for a restart.

Marks (`marks` / `restore`): the records as they were when the edge saved its map, persisted with it in
the same snapshot (edge_server.persist), so an edge restarted from the file refuses the history replay of
what the saved map already holds and takes what it does not.

Repairs (`repairs_due`): zenoh-ext's subscriber fetches what it misses from the robots' caches, but it
delivers each publisher's samples in order and drops, unannounced, any it receives after a newer one
(measured here: an edge restarted while a robot kept sighting received that robot's seqs 7.. live while
the history query for 5..6 was still out, and never got 5..6; `edgefleet bench history`). So the ledger
watches its own gaps: the newest gap, once open `grace_s` (the subscriber's own recovery had its chance),
is asked for again from the robot's cache (`Transport.fetch_history`), up to `max_fetches` times `retry_s`
apart (a new gap gets its own grace and tries); a record that began above seq 1 where the robot's cache
(`cache_depth`) may still hold what lies under it gets one backfill. At most `max_fetches_per_call`
fetches a call, the robots taking turns. What arrives goes through `admit` like any sighting.

Memory: at most `window` seqs above and below and `MAX_GIVEN_UP` given-up ranges in each of at most
1 + `EARLIER_RUNS` records for each of at most `max_robots` robots; sightings of robots beyond that are
taken unchecked. The earlier runs' records are saved with the marks too: a run taken for an earlier one
may be the robot's live run, whose cache a restarted edge meets again.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any

from edge_server.ledger_record import (
    EARLIER_RUNS,
    MAX_GAPS_REPORTED,
    MAX_GIVEN_UP,
    Placed,
    RunRecord,
    SightingMark,
    consistent,
    from_mark,
    held_after,
    keep_listed,
    ranges_text,
    to_mark,
)
from shared.transport import SIGHTINGS_HISTORY

log = logging.getLogger(__name__)

_NS_PER_S = 1_000_000_000
FETCH_MARGIN = 16
"""Samples asked for beyond the highest seq seen: those the robot sent since."""


class SightingLedger:
    """The module docstring says what it tracks; `admit` for every sighting, `repairs_due` every so often.
    `cache_depth`: how many sightings a robot's cache keeps (a backfill deeper than that finds nothing)."""

    def __init__(
        self,
        *,
        window: int = 1024,
        late_after_s: float = 1.0,
        max_robots: int = 4096,
        grace_s: float = 1.0,
        retry_s: float = 2.0,
        max_fetches: int = 3,
        max_fetches_per_call: int = 8,
        cache_depth: int = SIGHTINGS_HISTORY,
        run_silence_s: float = 3.0,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if min(window, max_robots, max_fetches_per_call, cache_depth) < 1 or max_fetches < 0:
            raise ValueError(
                "need window, max_robots, max_fetches_per_call, cache_depth >= 1 and max_fetches >= 0, "
                f"got {window}, {max_robots}, {max_fetches_per_call}, {cache_depth}, {max_fetches}"
            )
        for name, v in (
            ("late_after_s", late_after_s),
            ("grace_s", grace_s),
            ("retry_s", retry_s),
            ("run_silence_s", run_silence_s),
        ):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"need {name} >= 0, got {v}")
        self.window = window
        self.late_after_ns = int(late_after_s * _NS_PER_S)
        self.max_robots = max_robots
        self.grace_ns = int(grace_s * _NS_PER_S)
        self.retry_ns = int(retry_s * _NS_PER_S)
        self.max_fetches = max_fetches
        self.max_fetches_per_call = max_fetches_per_call
        self.cache_depth = cache_depth
        self.run_silence_ns = int(run_silence_s * _NS_PER_S)
        self.clock = clock
        """The ledger's clock (ns): when a run was last fresh, and when repairs are due."""
        self._robots: dict[str, RunRecord] = {}
        # robot id -> run -> the record of one of its earlier runs (of its current record's earlier_runs)
        self._earlier: dict[str, dict[int, RunRecord]] = {}
        self.duplicate = 0
        self.recovered = 0
        self.fetches = 0
        self.taken = 0  # sightings admitted, all robots: changes whenever `marks` does

    def admit(self, robot_id: str, seq: int, stamp_ns: int, *, age_ns: int, run_ns: int = 0) -> bool:
        """Whether sighting `seq` of `robot_id`'s run `run_ns` (0: unknown), stamped `stamp_ns` on the
        robot's clock and `age_ns` old on arrival, is new: True means integrate it."""
        r = self._robots.get(robot_id)
        run_ns = max(0, run_ns)
        fresh = age_ns <= self.late_after_ns
        now_ns = self.clock()
        if r is not None and run_ns and r.run_ns and run_ns != r.run_ns:
            # never ordered by value: a rebooted robot's clock may have stepped back. A run not seen
            # before is a restart when its sighting looks current (fresh, or stamped after every one
            # seen); a run seen before becomes current again when it sends a fresh sighting while the
            # current run has sent none for `run_silence_s` (its first sightings here were late). Any
            # other is a late sighting of an earlier run, checked against that run's own record
            if run_ns in r.earlier_runs:
                current = fresh and now_ns - r.last_fresh_ns >= self.run_silence_ns
            else:
                current = fresh or stamp_ns > r.newest_stamp_ns
            if not current:
                return self._admit_earlier(robot_id, r, seq, stamp_ns, age_ns, run_ns, now_ns)
            restarted = True
        else:  # a run unknown on either side: a lower seq with a newer stamp is a new run (the same known
            # run is never a restart: a seq the run already passed is a late one, or a copy)
            known = bool(run_ns) and r is not None and bool(r.run_ns)
            restarted = not known and r is not None and seq <= r.highest_seq and stamp_ns > r.newest_stamp_ns
        if seq < 1:  # robots count from 1: nothing to track it by
            return True if r is None else self._took(r, age_ns)
        if r is None or restarted:
            if r is None and len(self._robots) >= self.max_robots:
                return True
            r = self._start_run(robot_id, r, seq, stamp_ns, run_ns, now_ns)
        if fresh:
            r.last_fresh_ns = now_ns
        if self._refused(r, r.place(seq, stamp_ns, self.window)):
            return False
        return self._took(r, age_ns)

    def _start_run(
        self, robot_id: str, prev: RunRecord | None, seq: int, stamp_ns: int, run_ns: int, now_ns: int
    ) -> RunRecord:
        """Make run `run_ns` the robot's current one: its earlier record where it has one, else a record
        that begins at `seq`; `prev`, the record it replaces, becomes an earlier one."""
        earlier = self._earlier.setdefault(robot_id, {})
        again = earlier.pop(run_ns, None) if prev is not None and run_ns else None
        r = again if again is not None else RunRecord.starting(seq, stamp_ns, run_ns, now_ns)
        r.last_fresh_ns = now_ns
        self._robots[robot_id] = r
        self.taken += 1  # the marks change (a new current run) even if this sighting is refused
        if prev is None:
            return r
        r.carry_counters(prev)
        runs = [*prev.earlier_runs, *([prev.run_ns] if prev.run_ns else [])]
        r.earlier_runs = [x for x in runs if x != run_ns][-EARLIER_RUNS:]
        if prev.run_ns:
            prev.lost_counted_to = max(prev.lost_counted_to, prev.highest_seq)  # its gaps: in r.lost now
            earlier[prev.run_ns] = prev
        keep_listed(earlier, r.earlier_runs)
        if again is not None:  # its repairs start afresh: it was never repaired as an earlier run
            r.restart_repairs()
            log.info("%s: its run %d is its current one after all (a fresh sighting of it)", robot_id, run_ns)
        else:
            log.info("%s restarted (its sightings count from %d again)", robot_id, seq)
        return r

    def _admit_earlier(
        self,
        robot_id: str,
        r: RunRecord,
        seq: int,
        stamp_ns: int,
        age_ns: int,
        run_ns: int,
        now_ns: int,
    ) -> bool:
        """A sighting of run `run_ns`, an earlier run than current record `r`'s: checked against that run's
        own record (made here if this edge has none: a run it never met, or met before it restarted),
        counted on `r`."""
        if run_ns not in r.earlier_runs:
            r.earlier_runs = [*r.earlier_runs, run_ns][-EARLIER_RUNS:]
        earlier = self._earlier.setdefault(robot_id, {})
        keep_listed(earlier, r.earlier_runs)
        if seq >= 1:
            e = earlier.get(run_ns)
            if e is None:
                e = earlier[run_ns] = RunRecord.starting(seq, stamp_ns, run_ns, now_ns)
            lost = e.lost
            verdict = e.place(seq, stamp_ns, self.window)
            r.lost += e.lost - lost  # what that run's record gave up counts on the robot's row
            if self._refused(r, verdict):
                return False
        r.old_run += 1
        return self._took(r, age_ns)

    def _refused(self, r: RunRecord, verdict: Placed) -> bool:
        """Count a `RunRecord.place` verdict of 'duplicate' or 'stale' on the robot's record `r`: True if
        refused."""
        if verdict == "duplicate":
            r.duplicate += 1
            self.duplicate += 1
        elif verdict == "stale":
            r.stale += 1  # too deep to track, or given up: refused (counted, never fused twice)
        return verdict != "new"

    def _took(self, r: RunRecord, age_ns: int) -> bool:
        r.integrated += 1
        self.taken += 1
        if age_ns > self.late_after_ns:
            r.recovered += 1
            self.recovered += 1
        return True

    # ---- repairs -----------------------------------------------------------------------------------
    def repairs_due(self, now_ns: int) -> list[tuple[str, int]]:
        """(robot id, newest samples to ask its cache for), at most `max_fetches_per_call` of them: each
        robot whose newest gap has stayed open `grace_s` (again every `retry_s`, at most `max_fetches`
        times; a new gap starts again), and once a record that began above seq 1 where the robot's cache
        may still hold what is under it (its first samples may have been dropped on the way)."""
        due: list[tuple[str, int]] = []
        for rid, r in self._robots.items():
            if len(due) >= self.max_fetches_per_call:
                break
            if r.missing() > 0:
                newest_gap = r.gaps(None)[-1][0]
                if newest_gap != r.gap_key:
                    r.gap_key, r.gap_seen_ns, r.gap_fetches = newest_gap, now_ns, 0
                if (
                    r.gap_fetches < self.max_fetches
                    and now_ns - r.gap_seen_ns >= self.grace_ns
                    and now_ns - r.last_fetch_ns >= self.retry_ns
                ):
                    r.gap_fetches += 1
                    if r.gap_fetches == self.max_fetches:
                        log.warning(
                            "%s: sightings %s still missing: last try from its cache",
                            rid,
                            ranges_text(r.gaps(4)),
                        )
                    newest = min(r.highest_seq - r.contiguous_seq, self.cache_depth) + FETCH_MARGIN
                    due.append((rid, newest))
                    r.last_fetch_ns = now_ns
                continue
            r.gap_key = 0
            oldest_cached = r.highest_seq - self.cache_depth + 1
            if r.floor > max(1, oldest_cached) and not r.backfill_tried:
                if r.backfill_seen_ns == 0:
                    r.backfill_seen_ns = now_ns  # the grace starts at the first look
                elif now_ns - r.backfill_seen_ns >= self.grace_ns:
                    r.backfill_tried = True
                    due.append((rid, min(r.highest_seq, self.cache_depth) + FETCH_MARGIN))
                    r.last_fetch_ns = now_ns
        for rid, _ in due:
            self._robots[rid] = r = self._robots.pop(rid)  # to the end: the others come first next call
            r.fetches += 1
        self.fetches += len(due)
        return due

    # ---- persistence -------------------------------------------------------------------------------
    def marks(self) -> dict[str, SightingMark]:
        """robot id -> its record as a `SightingMark`: what a restarted edge needs to refuse the history
        replay of sightings it already holds (persist it with the fused map, in the same snapshot), the
        records of the robot's earlier runs included."""
        out = {}
        for rid, r in self._robots.items():
            earlier = self._earlier.get(rid, {})
            out[rid] = to_mark(r, [to_mark(earlier[run]) for run in r.earlier_runs if run in earlier])
        return out

    def restore(self, marks: dict[str, SightingMark]) -> None:
        """Start from saved `marks` (replacing every record): the seqs they hold count as taken. Raises
        ValueError, changing nothing, when a mark is inconsistent (`check` first to validate alone)."""
        self._robots, self._earlier = self._records(marks)
        now_ns = self.clock()
        for r in [*self._robots.values(), *(e for runs in self._earlier.values() for e in runs.values())]:
            r.last_fresh_ns = now_ns  # a run of the saved state is taken as current for a while yet
        if len(marks) > self.max_robots:
            log.warning(
                "the state holds the sightings of %d robots, this edge tracks %d: the others' are taken "
                "unchecked",
                len(marks),
                self.max_robots,
            )

    def check(self, marks: dict[str, SightingMark]) -> None:
        """Raise ValueError when `restore(marks)` would: a mark that contradicts itself."""
        self._records(marks)

    def _records(
        self, marks: dict[str, SightingMark]
    ) -> tuple[dict[str, RunRecord], dict[str, dict[int, RunRecord]]]:
        records: dict[str, RunRecord] = {}
        earlier: dict[str, dict[int, RunRecord]] = {}
        for rid, m in list(marks.items())[: self.max_robots]:
            runs = [e.run_ns for e in m.earlier]
            if not (
                consistent(m, self.window)
                and len(m.earlier_runs) <= EARLIER_RUNS
                and all(run > 0 for run in m.earlier_runs)
                and len(set(m.earlier_runs)) == len(m.earlier_runs)
                and m.run_ns not in m.earlier_runs
                and len(set(runs)) == len(runs)
                and all(run in m.earlier_runs for run in runs)
                and all(
                    consistent(e, self.window) and not e.earlier_runs and not e.earlier for e in m.earlier
                )
            ):
                raise ValueError(f"sightings mark of robot {rid!r} is inconsistent: {m}")
            r = records[rid] = from_mark(m)
            r.earlier_runs = list(m.earlier_runs)
            earlier[rid] = {e.run_ns: from_mark(e) for e in m.earlier}
        return records, earlier

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """robot id -> its row: `first_seq` the first seq this edge took itself; held are [floor,
        contiguous_seq] but the `given_up` ranges (`given_up_count` seqs in all, listed or not), `below`
        more under the floor, and everything up to highest_seq but the `gaps` (the oldest ones, [first,
        last]; `missing` counts them all); `stale` counts refused sightings it could not check, `old_run`
        those of an earlier run taken (each checked against that run's record)."""
        return {rid: r.row() for rid, r in sorted(self._robots.items())}


__all__ = [
    "EARLIER_RUNS",
    "FETCH_MARGIN",
    "MAX_GAPS_REPORTED",
    "MAX_GIVEN_UP",
    "SightingLedger",
    "SightingMark",
    "held_after",
]
