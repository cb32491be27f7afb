"""Which sightings of each robot the edge holds, by the robot's `Sightings.seq` (1, 2, ... per robot
process): the de-duplication behind "no lost sightings", the marks a restarted edge resumes from, and the
gaps it asks the robots' caches to fill again.

A robot's record: every seq in [floor, contiguous_seq] is held, and those in `above` (beyond a gap) and
`below` (under the floor, brought by a backfill). A second copy of a held seq is refused (`admit` False,
counted in `duplicate`); one older than `late_after_s` when it arrives (a replay after an outage or a link
cut) is taken and counted in `recovered`. A gap older than `window` seqs is given up (`lost`). A seq at or
below those seen with a stamp newer than every one seen is a restarted robot (its seq starts again): its
record starts over.

Marks (`marks` / `restore`): the records as they were when the edge saved its map, persisted with it in
the same snapshot (edge_server.persist), so an edge restarted from the file refuses the history replay of
what the saved map already holds and takes what it does not.

Repairs (`repairs_due`): zenoh-ext's subscriber fetches what it misses from the robots' caches, but it
delivers each publisher's samples in order and drops, unannounced, any it receives after a newer one
(measured here: an edge restarted while a robot kept sighting received that robot's seqs 7.. live while
the history query for 5..6 was still out, and never got 5..6). So the ledger watches its own gaps: a gap
that stays open `grace_s` (the subscriber's own recovery had its chance), or a record that began above
seq 1 (a first sample dropped), is asked for again from the robot's cache (`Transport.fetch_history`),
up to `max_fetches` times `retry_s` apart; what arrives goes through `admit` like any sighting.

Memory: at most `window` seqs above and below for each of at most `max_robots` robots; sightings of robots
beyond that are taken unchecked.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import msgspec

log = logging.getLogger(__name__)

_NS_PER_S = 1_000_000_000
MAX_GAPS_REPORTED = 16
"""`snapshot` lists at most this many gaps per robot (the oldest); `missing` counts them all."""
FETCH_MARGIN = 16
"""Samples asked for beyond the highest seq seen: those the robot sent since."""


class SightingMark(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """One robot's record as saved: seqs [floor, contiguous_seq], `above` and `below` are held, and
    `newest_stamp_ns` is the newest stamp among them (a restarted robot's are newer)."""

    floor: int
    contiguous_seq: int
    newest_stamp_ns: int
    above: list[int] = []
    below: list[int] = []


@dataclass
class _RobotSightings:
    floor: int  # the run of held seqs starts here: [floor, contiguous_seq]
    contiguous_seq: int
    highest_seq: int
    newest_stamp_ns: int
    first_seq: int  # the first seq this edge took itself (restored: the one after the saved run)
    above: set[int] = field(default_factory=set)  # held, beyond a gap
    below: set[int] = field(default_factory=set)  # held, under the floor (a backfill), not adjacent to it
    integrated: int = 0
    duplicate: int = 0
    recovered: int = 0
    lost: int = 0
    restarts: int = 0
    restored: int = 0  # seqs held from the saved state
    fetches: int = 0
    # repairs: when the current gap was first seen (0: none), fetches for it, the last one; the backfill
    gap_seen_ns: int = 0
    gap_fetches: int = 0
    last_fetch_ns: int = 0
    backfill_seen_ns: int = 0
    backfill_tried: bool = False

    def missing(self) -> int:
        return self.highest_seq - self.contiguous_seq - len(self.above)

    def gaps(self, limit: int = MAX_GAPS_REPORTED) -> list[list[int]]:
        """The oldest `limit` gaps above the floor, as [first, last] seq ranges."""
        out: list[list[int]] = []
        expect = self.contiguous_seq + 1
        for s in sorted(self.above):
            if len(out) >= limit:
                break
            if s > expect:
                out.append([expect, s - 1])
            expect = s + 1
        return out

    def lowest_missing(self) -> int:
        return self.contiguous_seq + 1

    def row(self) -> dict[str, Any]:
        return {
            "first_seq": self.first_seq,
            "floor": self.floor,
            "below": len(self.below),
            "contiguous_seq": self.contiguous_seq,
            "highest_seq": self.highest_seq,
            "missing": self.missing(),
            "gaps": self.gaps(),
            "integrated": self.integrated,
            "duplicate": self.duplicate,
            "recovered": self.recovered,
            "lost": self.lost,
            "restarts": self.restarts,
            "restored": self.restored,
            "fetches": self.fetches,
        }

    def holds(self, seq: int) -> bool:
        return self.floor <= seq <= self.contiguous_seq or seq in self.above or seq in self.below


class SightingLedger:
    """The module docstring says what it tracks; `admit` for every sighting, `repairs_due` every so often."""

    def __init__(
        self,
        *,
        window: int = 1024,
        late_after_s: float = 1.0,
        max_robots: int = 4096,
        grace_s: float = 1.0,
        retry_s: float = 2.0,
        max_fetches: int = 3,
    ) -> None:
        if window < 1 or max_robots < 1 or max_fetches < 0:
            raise ValueError(
                f"need window, max_robots >= 1 and max_fetches >= 0, "
                f"got {window}, {max_robots}, {max_fetches}"
            )
        for name, v in (("late_after_s", late_after_s), ("grace_s", grace_s), ("retry_s", retry_s)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"need {name} >= 0, got {v}")
        self.window = window
        self.late_after_ns = int(late_after_s * _NS_PER_S)
        self.max_robots = max_robots
        self.grace_ns = int(grace_s * _NS_PER_S)
        self.retry_ns = int(retry_s * _NS_PER_S)
        self.max_fetches = max_fetches
        self._robots: dict[str, _RobotSightings] = {}
        self.duplicate = 0
        self.recovered = 0
        self.fetches = 0
        self.taken = 0  # sightings admitted, all robots: changes whenever `marks` does

    def admit(self, robot_id: str, seq: int, stamp_ns: int, *, age_ns: int) -> bool:
        """Whether sighting `seq` of `robot_id` (stamped `stamp_ns` on the robot's clock, `age_ns` old on
        arrival) is new: True means integrate it."""
        r = self._robots.get(robot_id)
        restarted = r is not None and seq <= r.highest_seq and stamp_ns > r.newest_stamp_ns
        if r is None or restarted:
            if r is None and len(self._robots) >= self.max_robots:
                return True
            prev = r
            r = self._robots[robot_id] = _RobotSightings(seq, seq - 1, seq - 1, stamp_ns, seq)
            if prev is not None:
                r.restarts = prev.restarts + 1
                r.integrated, r.duplicate, r.recovered, r.fetches = (
                    prev.integrated,
                    prev.duplicate,
                    prev.recovered,
                    prev.fetches,
                )
                r.lost = prev.lost + prev.missing()
        if r.holds(seq) or seq < r.floor - self.window:
            r.duplicate += 1
            self.duplicate += 1
            return False
        if seq < r.floor:  # a backfill: under the run this record began with
            r.below.add(seq)
            while r.floor - 1 in r.below:
                r.floor -= 1
                r.below.discard(r.floor)
        else:
            r.above.add(seq)
            r.highest_seq = max(r.highest_seq, seq)
            if r.highest_seq - r.contiguous_seq > self.window:  # give the oldest gaps up
                floor = r.highest_seq - self.window
                kept = {s for s in r.above if s > floor}
                r.lost += floor - r.contiguous_seq - (len(r.above) - len(kept))
                r.above, r.contiguous_seq = kept, floor
            while r.contiguous_seq + 1 in r.above:
                r.contiguous_seq += 1
                r.above.discard(r.contiguous_seq)
        r.newest_stamp_ns = max(r.newest_stamp_ns, stamp_ns)
        r.integrated += 1
        self.taken += 1
        if age_ns > self.late_after_ns:
            r.recovered += 1
            self.recovered += 1
        return True

    # ---- repairs -----------------------------------------------------------------------------------
    def repairs_due(self, now_ns: int) -> list[tuple[str, int]]:
        """(robot id, newest samples to ask its cache for) for each robot whose gap has stayed open
        `grace_s` (again every `retry_s`, at most `max_fetches` times a gap), and once for a record that
        began above seq 1 (its first samples may have been dropped). Counts the fetches it hands out."""
        due: list[tuple[str, int]] = []
        for rid, r in self._robots.items():
            if r.missing() > 0:
                if r.gap_seen_ns == 0:
                    r.gap_seen_ns, r.gap_fetches = now_ns, 0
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
                            _ranges(r.gaps(4)),
                        )
                    due.append((rid, r.highest_seq - r.lowest_missing() + 1 + FETCH_MARGIN))
                    r.last_fetch_ns = now_ns
                continue
            r.gap_seen_ns = 0
            if r.floor > 1 and not r.backfill_tried:
                if r.backfill_seen_ns == 0:
                    r.backfill_seen_ns = now_ns  # the grace starts at the first look
                elif now_ns - r.backfill_seen_ns >= self.grace_ns:
                    r.backfill_tried = True
                    due.append((rid, r.highest_seq + FETCH_MARGIN))
                    r.last_fetch_ns = now_ns
        for rid, _ in due:
            self._robots[rid].fetches += 1
        self.fetches += len(due)
        return due

    # ---- persistence -------------------------------------------------------------------------------
    def marks(self) -> dict[str, SightingMark]:
        """robot id -> its record as a `SightingMark`: what a restarted edge needs to refuse the history
        replay of sightings it already holds (persist it with the fused map, in the same snapshot)."""
        return {
            rid: SightingMark(r.floor, r.contiguous_seq, r.newest_stamp_ns, sorted(r.above), sorted(r.below))
            for rid, r in self._robots.items()
        }

    def restore(self, marks: dict[str, SightingMark]) -> None:
        """Start from saved `marks` (replacing every record): the seqs they hold count as taken. Raises
        ValueError, changing nothing, when a mark is inconsistent (`check` first to validate alone)."""
        self._robots = self._records(marks)

    def check(self, marks: dict[str, SightingMark]) -> None:
        """Raise ValueError when `restore(marks)` would: a mark that contradicts itself."""
        self._records(marks)

    def _records(self, marks: dict[str, SightingMark]) -> dict[str, _RobotSightings]:
        records: dict[str, _RobotSightings] = {}
        for rid, m in list(marks.items())[: self.max_robots]:
            above, below = set(m.above), set(m.below)
            if not (
                1 <= m.floor <= m.contiguous_seq + 1
                and all(m.contiguous_seq + 1 < s <= m.contiguous_seq + 1 + self.window for s in above)
                and all(m.floor - self.window <= s < m.floor - 1 for s in below)
                and len(above) == len(m.above)
                and len(below) == len(m.below)
            ):
                raise ValueError(f"sightings mark of robot {rid!r} is inconsistent: {m}")
            highest = max(above, default=m.contiguous_seq)
            r = _RobotSightings(m.floor, m.contiguous_seq, highest, m.newest_stamp_ns, m.contiguous_seq + 1)
            r.above, r.below = above, below
            r.restored = m.contiguous_seq - m.floor + 1 + len(above) + len(below)
            r.backfill_tried = True  # the saved edge had its chance
            records[rid] = r
        return records

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """robot id -> {"first_seq", "floor", "below", "contiguous_seq", "highest_seq", "missing", "gaps",
        "integrated", "duplicate", "recovered", "lost", "restarts", "restored", "fetches"}: `first_seq`
        the first seq this edge took itself; held are [floor, contiguous_seq], `below` more under the
        floor, and everything up to highest_seq but the `gaps` (the oldest ones, [first, last])."""
        return {rid: r.row() for rid, r in sorted(self._robots.items())}


def _ranges(gaps: list[list[int]]) -> str:
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in gaps)


def held_after(row: dict[str, Any], after_seq: int, up_to_seq: int) -> int:
    """How many of the seqs in (after_seq, up_to_seq] a ledger `snapshot` row says the edge holds:
    everything from its floor to its highest seq but its gaps (a row with more gaps than it lists
    counts the unlisted ones as missing too). Seqs under the floor count as missing even where a
    backfill brought some (`below` is a count): this errs towards loss, never away from it."""
    lo, hi = after_seq + 1, up_to_seq
    if hi < lo:
        return 0
    floor, highest = int(row["floor"]), int(row["highest_seq"])
    held = max(0, min(hi, highest) - max(lo, floor) + 1)
    listed = 0
    for a, b in row.get("gaps", []):
        listed += int(b) - int(a) + 1
        held -= max(0, min(hi, int(b)) - max(lo, int(a)) + 1)
    unlisted = int(row["missing"]) - listed
    if unlisted > 0:
        held -= min(unlisted, held)
    return max(0, held)


__all__ = ["FETCH_MARGIN", "MAX_GAPS_REPORTED", "SightingLedger", "SightingMark", "held_after"]
