"""Sequence numbers that may only grow as fast as their sender can count: a forged jump far ahead is
refused instead of locking the sender's real messages out.

A sender counts its messages of one stream from 1 within one run (`run_ns`: a robot process's start, an
edge's term). A seq may lie at most `max_rate_hz` per second plus `slack` ahead of the newest one taken,
and the run as a whole may grow no faster than that since the receiver first heard of it: one forged
message gets at most `slack` ahead, and a forger that keeps sending gets ahead no faster than the rate
allows. In an ordered stream a seq not newer than the newest one taken is refused ("old"), unless
nothing newer has come for `run_silence_s`: then the run starts again from it, so a forged seq ahead of
the sender's shuts its real messages out for that long at most. A message of another run is refused
while the current run has been heard within `run_silence_s` (a restarted sender sends no more of its old
run, so its new one takes over then). Pure logic on the receiver's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

_NS_PER_S: Final = 1_000_000_000


@dataclass(frozen=True)
class SeqLimits:
    """How fast a run's seq may grow (per second, plus `slack`) and how long a run must be silent before
    another run of the same sender replaces it (s)."""

    max_rate_hz: float = 100.0
    slack: int = 512
    run_silence_s: float = 3.0


@dataclass
class SeqRun:
    """One run of a stream as the receiver knows it: its first seq and when it was heard (receiver ns),
    the newest seq taken and when."""

    run_ns: int
    first_seq: int
    first_ns: int
    last_seq: int
    last_ns: int

    @classmethod
    def starting(cls, run_ns: int, seq: int, now_ns: int) -> SeqRun:
        return cls(run_ns, seq, now_ns, seq, now_ns)

    def highest_plausible(self, now_ns: int, limits: SeqLimits) -> int:
        """The highest seq this run can have counted to by `now_ns`: within the rate (plus the slack) of
        the newest one taken, and of the run's first."""
        since_last_s = max(0, now_ns - self.last_ns) / _NS_PER_S
        since_first_s = max(0, now_ns - self.first_ns) / _NS_PER_S
        return (
            min(
                self.last_seq + math.ceil(limits.max_rate_hz * since_last_s),
                self.first_seq + math.ceil(limits.max_rate_hz * since_first_s),
            )
            + limits.slack
        )


def admit_seq(
    run: SeqRun | None, seq: int, run_ns: int, now_ns: int, limits: SeqLimits, *, ordered: bool = True
) -> tuple[SeqRun, str | None]:
    """(the run to keep, None if `seq` of run `run_ns` is taken at `now_ns`, else the refusal: "old",
    "seq_jump" or "other_run").

    ordered: a seq must be newer than the last taken ("old" otherwise); False for streams whose order
    another part keeps (sightings: the edge's ledger takes late and replayed ones)."""
    if run is None:
        return SeqRun.starting(run_ns, seq, now_ns), None
    if run_ns != run.run_ns:
        if now_ns - run.last_ns < limits.run_silence_s * _NS_PER_S:
            return run, "other_run"
        return SeqRun.starting(run_ns, seq, now_ns), None  # the current run fell silent: a restart
    if ordered and seq <= run.last_seq:
        if now_ns - run.last_ns < limits.run_silence_s * _NS_PER_S:
            return run, "old"
        return SeqRun.starting(run_ns, seq, now_ns), None  # nothing newer for a while: start from it
    if seq > run.highest_plausible(now_ns, limits):
        return run, "seq_jump"
    run.last_seq = max(run.last_seq, seq)
    run.last_ns = now_ns
    return run, None


__all__ = ["SeqLimits", "SeqRun", "admit_seq"]
