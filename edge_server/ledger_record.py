"""One run's record in the sightings ledger (edge_server.ledger): which seqs of one run of a robot the
edge holds, the gaps and given-up ranges among them, its counters, and the `SightingMark` it is saved as.

A record holds every seq in [floor, contiguous_seq] but the given-up ranges, and those in `above`
(beyond a gap) and `below` (under the floor, brought by a backfill). A gap more than the ledger's
`window` seqs behind is given up (counted in `lost`, its range kept so that a late copy is refused as
stale). Pure data and arithmetic: the ledger decides which record a sighting goes to.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any, Literal

import msgspec

EARLIER_RUNS = 4
"""Runs of a robot remembered, each with its record, before its current one: a late sighting of one is
not a restart, and is checked against that run's record."""
MAX_GIVEN_UP = 32
"""Given-up seq ranges kept per robot (the newest); `given_up_count` counts them all."""
MAX_GAPS_REPORTED = 16
"""`snapshot` lists at most this many gaps per robot (the oldest); `missing` counts them all."""

Placed = Literal["new", "duplicate", "stale"]
"""What `RunRecord.place` made of a seq: entered, held already, or given up / too deep to track."""


class SightingMark(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """One robot's record as saved: of its run `run_ns` (0: unknown), seqs [floor, contiguous_seq] but the
    `given_up` ranges, `above` and `below` are held; `newest_stamp_ns` is the newest stamp among them
    (a restarted robot's are newer), `given_up_count` counts the given-up seqs, listed or not,
    `earlier_runs` are the robot's runs before this one, and `earlier` the records of those this edge
    met (each a mark of its own, with no `earlier_runs` or `earlier`)."""

    floor: int
    contiguous_seq: int
    newest_stamp_ns: int
    above: list[int] = []
    below: list[int] = []
    run_ns: int = 0
    given_up: list[tuple[int, int]] = []
    given_up_count: int = 0
    earlier_runs: list[int] = []
    earlier: list[SightingMark] = []


@dataclass
class RunRecord:
    """The seqs of one run the edge holds, and what happened to the others (module docstring)."""

    floor: int  # the run of held seqs starts here: [floor, contiguous_seq], less the given-up ranges
    contiguous_seq: int
    highest_seq: int
    newest_stamp_ns: int
    first_seq: int  # the first seq this edge took itself (restored: the one after the saved run)
    run_ns: int = 0  # the robot process's run (Sightings.run_ns; 0: unknown)
    earlier_runs: list[int] = field(default_factory=list)  # the robot's last EARLIER_RUNS runs before it
    above: set[int] = field(default_factory=set)  # held, beyond a gap
    below: set[int] = field(default_factory=set)  # held, under the floor (a backfill), not adjacent to it
    given_up: list[tuple[int, int]] = field(default_factory=list)  # newest MAX_GIVEN_UP ranges
    given_up_count: int = 0  # seqs given up in this run, listed or not
    integrated: int = 0
    duplicate: int = 0
    stale: int = 0  # refused: given up, or too far under the floor to track
    old_run: int = 0  # taken: sightings of an earlier run of the robot (checked against its record)
    recovered: int = 0
    lost: int = 0  # given up, all runs
    restarts: int = 0
    restored: int = 0  # seqs held from the saved state
    fetches: int = 0
    # repairs: the newest gap's first seq when it was first seen, when, the fetches since; the backfill
    gap_key: int = 0
    gap_seen_ns: int = 0
    gap_fetches: int = 0
    last_fetch_ns: int = 0
    backfill_seen_ns: int = 0
    backfill_tried: bool = False
    last_fresh_ns: int = 0  # the ledger's clock when this run last sent a fresh sighting (or began here)
    lost_counted_to: int = (
        0  # what was missing up to this seq is in `lost` already (it stopped being current)
    )

    @classmethod
    def starting(cls, seq: int, stamp_ns: int, run_ns: int, now_ns: int) -> RunRecord:
        """A record of run `run_ns` that begins at `seq`, met at `now_ns` on the ledger's clock."""
        return cls(seq, seq - 1, seq - 1, stamp_ns, seq, run_ns, last_fresh_ns=now_ns)

    def missing(self) -> int:
        return self.highest_seq - self.contiguous_seq - len(self.above)

    def gaps(self, limit: int | None = MAX_GAPS_REPORTED) -> list[list[int]]:
        """The oldest `limit` (None: all) gaps above the run, as [first, last] seq ranges."""
        out: list[list[int]] = []
        expect = self.contiguous_seq + 1
        for s in sorted(self.above):
            if limit is not None and len(out) >= limit:
                break
            if s > expect:
                out.append([expect, s - 1])
            expect = s + 1
        return out

    def row(self) -> dict[str, Any]:
        return {
            "first_seq": self.first_seq,
            "floor": self.floor,
            "below": len(self.below),
            "contiguous_seq": self.contiguous_seq,
            "highest_seq": self.highest_seq,
            "missing": self.missing(),
            "gaps": self.gaps(),
            "given_up": [list(g) for g in self.given_up],
            "given_up_count": self.given_up_count,
            "run_ns": self.run_ns,
            "integrated": self.integrated,
            "duplicate": self.duplicate,
            "stale": self.stale,
            "old_run": self.old_run,
            "recovered": self.recovered,
            "lost": self.lost,
            "restarts": self.restarts,
            "restored": self.restored,
            "fetches": self.fetches,
        }

    def given_up_at(self, seq: int) -> bool:
        return any(a <= seq <= b for a, b in self.given_up)

    def holds(self, seq: int) -> bool:
        if self.floor <= seq <= self.contiguous_seq:
            return not self.given_up_at(seq)
        return seq in self.above or seq in self.below

    def place(self, seq: int, stamp_ns: int, window: int) -> Placed:
        """Enter `seq` (>= 1): 'duplicate' (held already), 'stale' (given up, or more than `window` under
        the floor) or 'new' (entered; the gaps more than `window` behind the highest seq given up)."""
        if self.holds(seq):
            return "duplicate"
        if seq < self.floor - window or self.given_up_at(seq):
            return "stale"
        if seq < self.floor:  # a backfill: under the run this record began with
            self.below.add(seq)
            while self.floor - 1 in self.below:
                self.floor -= 1
                self.below.discard(self.floor)
        else:
            self.above.add(seq)
            self.highest_seq = max(self.highest_seq, seq)
            if self.highest_seq - self.contiguous_seq > window:  # give the oldest gaps up
                self.give_up(self.highest_seq - window)
            while self.contiguous_seq + 1 in self.above:
                self.contiguous_seq += 1
                self.above.discard(self.contiguous_seq)
        self.newest_stamp_ns = max(self.newest_stamp_ns, stamp_ns)
        return "new"

    def give_up(self, to_seq: int) -> None:
        """Move the run's end to `to_seq`: the seqs up to it that are not held are given up."""
        counted = 0  # given-up seqs not in `lost` yet

        def add(a: int, b: int) -> None:
            nonlocal counted
            counted += max(0, b - max(a, self.lost_counted_to + 1) + 1)
            if self.given_up and self.given_up[-1][1] == a - 1:
                self.given_up[-1] = (self.given_up[-1][0], b)
            else:
                self.given_up.append((a, b))

        start = self.contiguous_seq + 1
        for s in sorted(x for x in self.above if x <= to_seq):
            if s > start:
                add(start, s - 1)
            start = s + 1
        if to_seq >= start:
            add(start, to_seq)
        count = to_seq - self.contiguous_seq - sum(1 for x in self.above if x <= to_seq)
        self.given_up_count += count
        self.lost += counted
        del self.given_up[:-MAX_GIVEN_UP]
        self.above = {x for x in self.above if x > to_seq}
        self.contiguous_seq = to_seq

    def carry_counters(self, prev: RunRecord) -> None:
        """Take on the counters of `prev`, the robot's record this one replaces as its current one: its
        restarts plus this one, and what it missed counted lost."""
        self.restarts = prev.restarts + 1
        self.integrated, self.duplicate, self.stale, self.old_run = (
            prev.integrated,
            prev.duplicate,
            prev.stale,
            prev.old_run,
        )
        self.recovered, self.fetches = prev.recovered, prev.fetches
        self.lost = prev.lost + prev.missing()

    def restart_repairs(self) -> None:
        """Forget the repairs tried (a record that becomes current again was never repaired as an earlier
        run's)."""
        self.gap_key = self.gap_seen_ns = self.gap_fetches = self.last_fetch_ns = self.backfill_seen_ns = 0
        self.backfill_tried = False


def keep_listed(earlier: dict[int, RunRecord], runs: list[int]) -> None:
    """Drop the records of runs no longer in `runs` (a robot's earlier_runs, its newest EARLIER_RUNS)."""
    for run in [x for x in earlier if x not in runs]:
        del earlier[run]


def to_mark(r: RunRecord, earlier: list[SightingMark] | None = None) -> SightingMark:
    """Record `r` as saved; an earlier run's (`earlier` None) without runs of its own."""
    return SightingMark(
        r.floor,
        r.contiguous_seq,
        r.newest_stamp_ns,
        sorted(r.above),
        sorted(r.below),
        r.run_ns,
        list(r.given_up),
        r.given_up_count,
        list(r.earlier_runs) if earlier is not None else [],
        earlier or [],
    )


def from_mark(m: SightingMark) -> RunRecord:
    """The record a consistent mark `m` saved (its runs and counters aside)."""
    c = m.contiguous_seq
    r = RunRecord(m.floor, c, max(m.above, default=c), m.newest_stamp_ns, c + 1, m.run_ns)
    r.above, r.below = set(m.above), set(m.below)
    r.given_up, r.given_up_count = [(a, b) for a, b in m.given_up], m.given_up_count
    r.restored = c - m.floor + 1 - m.given_up_count + len(m.above) + len(m.below)
    r.backfill_tried = True  # the saved edge had its chance
    return r


def consistent(m: SightingMark, window: int) -> bool:
    """Whether mark `m` (its own record, not its earlier runs) could have been saved by a ledger of
    `window`."""
    c = m.contiguous_seq
    listed = sum(b - a + 1 for a, b in m.given_up)
    return (
        1 <= m.floor <= c + 1
        and m.run_ns >= 0
        and all(c + 1 < s <= c + window for s in m.above)
        and all(max(1, m.floor - window) <= s < m.floor - 1 for s in m.below)
        and len(set(m.above)) == len(m.above)
        and len(set(m.below)) == len(m.below)
        and len(m.given_up) <= MAX_GIVEN_UP
        and all(m.floor <= a <= b <= c for a, b in m.given_up)
        and all(b1 < a2 for (_, b1), (a2, _) in itertools.pairwise(m.given_up))
        and listed <= m.given_up_count <= c - m.floor + 1
    )


def ranges_text(gaps: list[list[int]]) -> str:
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in gaps)


def held_after(row: dict[str, Any], after_seq: int, up_to_seq: int) -> int:
    """How many of the seqs in (after_seq, up_to_seq] a ledger `snapshot` row says the edge holds:
    everything from its floor to its highest seq but its gaps and given-up ranges. Where the row
    counts more of either than it lists, the unlisted ones count as missing in the range too, and seqs
    under the floor count as missing even where a backfill brought some (`below` is a count): this
    errs towards loss, never away from it."""
    lo, hi = after_seq + 1, up_to_seq
    if hi < lo:
        return 0
    floor, highest = int(row["floor"]), int(row["highest_seq"])
    held = max(0, min(hi, highest) - max(lo, floor) + 1)
    for ranges, total in ((row.get("gaps", []), row["missing"]), (row["given_up"], row["given_up_count"])):
        listed = 0
        for a, b in ranges:
            listed += int(b) - int(a) + 1
            held -= max(0, min(hi, int(b)) - max(lo, int(a)) + 1)
        held -= min(max(0, int(total) - listed), max(0, held))
    return max(0, held)


__all__ = [
    "EARLIER_RUNS",
    "MAX_GAPS_REPORTED",
    "MAX_GIVEN_UP",
    "RunRecord",
    "SightingMark",
    "consistent",
    "from_mark",
    "held_after",
    "keep_listed",
    "ranges_text",
    "to_mark",
]
