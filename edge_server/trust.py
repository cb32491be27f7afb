"""What the edge believes of what arrives: sequence numbers that may only grow as fast as a robot can
send, and evidence that may only come from where a present robot can be and reach what it can see.

The wire schemas (shared.messages, shared.bounds) already refuse values that no receiver could take:
coordinates beyond the map plus a margin, stamps far from the edge's clock, lists over their limits. The
checks here need what the edge knows of each robot:

- **Sequence numbers** (shared.seqrun: the registry's poses and statuses, the sightings here): a robot
  counts each stream from 1 within one run of its process (`run_ns`); a seq further ahead than
  `max_rate_hz` allows since the edge first heard of the run (plus `seq_slack`) is refused
  (`seq_jump`) and cannot lock the robot's real messages out; another run is refused (`other_run`)
  while the current one has been heard within `run_silence_s`, and takes over once it is silent, or at
  once when the robot's token comes back (the registry starts over at every presence change).
- **Evidence** (`EvidenceGate`): a sighting counts only from a robot that is present (its liveliness
  token) and registered (the registry holds its pose); its origin must lie within `max_speed_mps` × the
  time between the sighting and the robot's nearest known pose, plus `origin_margin_m`; every hit and
  free end within `sensor_range_m` + `range_margin_m` of the origin; and the robot within its rate
  (a token bucket of `sightings_rate_hz`, `sightings_burst` deep: a history replay of a robot's cache
  fits; a sighting costs a token when it counts or when a check after the rate refuses it, so a flood
  of bad evidence meets the rate limit too; a copy the ledger holds already costs none). A sighting
  that arrives before its robot's token or first pose (a replay racing them when the edge starts)
  waits up to `hold_s`, then is refused. Every refusal has a reason (`REFUSALS`), which the server
  counts.

What these checks cannot stop is a robot, or a peer speaking as one, that lies within them: docs/
reliability.md ("The trust model") says what the router's mutual TLS and access rules add.
"""

from __future__ import annotations

import bisect
import collections
import math
from dataclasses import dataclass, field
from typing import Final

from shared.messages import Pose, Sightings
from shared.seqrun import SeqLimits, SeqRun, admit_seq

_NS_PER_S: Final = 1_000_000_000

REFUSALS: Final = frozenset(
    {
        "old",  # a seq not newer than the last one taken (the registry's ordering)
        "seq_jump",  # a seq further ahead than the robot could have counted
        "other_run",  # another run of the robot while its current one is alive
        "not_present",  # evidence from a robot whose liveliness token is not up
        "unregistered",  # evidence from a robot the registry has no pose of
        "origin_far",  # a scan taken where the robot cannot have been
        "beyond_range",  # a hit or free end beyond the sensor's reach from the origin
        "too_old",  # evidence older than the robot's known track allows to check
        "rate_limited",  # more evidence than a robot sends
    }
)
"""Every reason a check here refuses a message for (the edge's metrics count them by reason)."""


@dataclass(frozen=True)
class TrustConfig:
    """The edge's plausibility checks (module docstring). Speeds in m/s, times in seconds."""

    max_rate_hz: float = 250.0
    """The fastest a run's pose or status seq may grow (poses: 10-50 Hz, every control tick up to 200 Hz
    in central mode)..."""
    seq_slack: int = 50
    """... and how far ahead of it a seq may be (shared.seqrun)."""
    sightings_max_rate_hz: float = 20.0
    """The fastest a run's sightings seq may grow (robots send at most 4 a second)..."""
    sightings_seq_slack: int = 512
    """... and how far ahead of it: a robot's whole cache of sightings (256) replayed at once."""
    run_silence_s: float = 3.0
    """A new run of a robot replaces its current one once the current one has been silent this long."""
    max_speed_mps: float = 1.5
    """The fastest a robot may have moved between a pose and a sighting (the fleet's robots: 0.5)."""
    origin_margin_m: float = 1.0
    sensor_range_m: float = 5.0
    range_margin_m: float = 0.5
    track_period_s: float = 0.5
    """A robot's known poses are kept this far apart ..."""
    track_s: float = 120.0
    """... for this long: evidence older than the track is checked against its oldest pose, up to
    `track_s` before it."""
    sightings_rate_hz: float = 10.0
    sightings_burst: int = 300
    hold_s: float = 2.0
    """How long a sighting waits for its robot's token and first pose."""
    max_held: int = 2048
    """Sightings waiting at most, all robots together (the oldest are refused first)."""
    stamp_past_s: float = 600.0
    """Stamps older than this on the edge's clock (after the robot's clock offset) are refused..."""
    stamp_future_s: float = 30.0
    """... and so are stamps this far ahead."""
    margin_m: float = 10.0
    """Coordinates must lie within the map plus this margin."""

    @property
    def seq_limits(self) -> SeqLimits:
        """The sequence-number rules for poses and statuses (shared.seqrun)."""
        return SeqLimits(self.max_rate_hz, self.seq_slack, self.run_silence_s)

    @property
    def sightings_seq_limits(self) -> SeqLimits:
        """The sequence-number rules for sightings."""
        return SeqLimits(self.sightings_max_rate_hz, self.sightings_seq_slack, self.run_silence_s)

    def __post_init__(self) -> None:
        for name in (
            "max_rate_hz",
            "sightings_max_rate_hz",
            "run_silence_s",
            "max_speed_mps",
            "origin_margin_m",
            "sensor_range_m",
            "range_margin_m",
            "track_period_s",
            "track_s",
            "sightings_rate_hz",
            "hold_s",
            "stamp_past_s",
            "stamp_future_s",
            "margin_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        if min(self.seq_slack, self.sightings_seq_slack, self.max_held) < 0 or self.sightings_burst < 1:
            raise ValueError(
                "need seq_slack >= 0, sightings_burst >= 1, max_held >= 0, got "
                f"{self.seq_slack}, {self.sightings_burst}, {self.max_held}"
            )


# ---- evidence --------------------------------------------------------------------------------------------


@dataclass
class _Bucket:
    tokens: float
    at_ns: int

    def refill(self, now_ns: int, rate_hz: float, depth: int) -> None:
        self.tokens = min(float(depth), self.tokens + rate_hz * max(0, now_ns - self.at_ns) / _NS_PER_S)
        self.at_ns = now_ns


@dataclass
class _Robot:
    """What the gate knows of one robot: a sparse track of its poses (robot clock stamps; the last entry
    is always the newest pose, the others `track_period_s` apart), its sightings' seq run and its rate
    bucket."""

    stamps_ns: list[int] = field(default_factory=list)
    xy: list[tuple[float, float]] = field(default_factory=list)
    appended_ns: int = 0  # the stamp of the newest entry kept for good (the last one moves on)
    seqs: SeqRun | None = None
    bucket: _Bucket | None = None


@dataclass(frozen=True)
class Held:
    """A sighting waiting for its robot's token or first pose since `since_ns` (edge clock), and why."""

    sightings: Sightings
    received_ns: int
    since_ns: int
    why: str = "not_present"


class EvidenceGate:
    """Decides which sightings count (module docstring). Fed every pose the registry takes
    (`on_pose`), asked for every sighting (`check`, then `took` once the ledger took it), told when a
    robot's presence changes (`forget`). Pure logic: presence and poses come in as arguments."""

    def __init__(self, config: TrustConfig | None = None) -> None:
        self.cfg = config or TrustConfig()
        self._robots: dict[str, _Robot] = {}
        self._held: collections.deque[Held] = collections.deque()

    def on_pose(self, pose: Pose) -> None:
        """A pose the registry took: it joins the robot's track (`track_period_s` apart, `track_s` long,
        the newest pose always at its end). A robot clock that steps back starts the track again."""
        r = self._robots.setdefault(pose.robot_id, _Robot())
        t = pose.stamp_ns
        if r.stamps_ns and t < r.stamps_ns[-1] - _NS_PER_S:
            r.stamps_ns, r.xy = [], []  # its clock stepped back: what came before is on another clock
        elif r.stamps_ns and t <= r.stamps_ns[-1]:
            return  # not newer than the track's end
        period_ns = int(self.cfg.track_period_s * _NS_PER_S)
        if r.stamps_ns and t - r.appended_ns < period_ns:
            r.stamps_ns[-1], r.xy[-1] = t, (pose.x_m, pose.y_m)  # the end moves on
        else:
            r.stamps_ns.append(t)
            r.xy.append((pose.x_m, pose.y_m))
            r.appended_ns = t
        keep_from = bisect.bisect_left(r.stamps_ns, t - int(self.cfg.track_s * _NS_PER_S))
        if keep_from > 0:
            del r.stamps_ns[:keep_from], r.xy[:keep_from]

    def forget(self, robot_id: str, *, rate: bool = False) -> None:
        """The robot's token appeared or went: its track and run start over (its rate too, with `rate`:
        for a robot the edge forgets altogether; a token that comes and goes gets no fresh burst)."""
        r = self._robots.get(robot_id)
        if r is None:
            return
        if rate or r.bucket is None:
            del self._robots[robot_id]
        else:
            self._robots[robot_id] = _Robot(bucket=r.bucket)

    def robots(self) -> list[str]:
        """The ids the gate keeps anything of (bounded by the callers: the registry's robots)."""
        return list(self._robots)

    def check(self, s: Sightings, *, present: bool, now_ns: int) -> str | None:
        """None if sighting `s` may count now (then the ledger's `admit`, then `took`), else why not.
        `present`: the robot's token is up and the registry holds it."""
        r = self._robots.get(s.robot_id)
        if not present:
            return "not_present"
        if r is None or not r.stamps_ns:
            return "unregistered"
        cfg = self.cfg
        if r.bucket is None:
            r.bucket = _Bucket(float(cfg.sightings_burst), now_ns)
        r.bucket.refill(now_ns, cfg.sightings_rate_hz, cfg.sightings_burst)
        if r.bucket.tokens < 1.0:  # first: the cheapest check, and what a flood meets
            return "rate_limited"
        why = self._judge(r, s, now_ns)
        if why is not None:  # refused evidence costs a token too: a flood of it meets the rate limit
            r.bucket.tokens -= 1.0
        return why

    def _judge(self, r: _Robot, s: Sightings, now_ns: int) -> str | None:
        """The checks after the rate limit: where the scan was taken, how far it reaches, its seq."""
        cfg = self.cfg
        if (why := self._origin(r, s)) is not None:
            return why
        reach2 = (cfg.sensor_range_m + cfg.range_margin_m) ** 2
        ox, oy = s.origin_x_m, s.origin_y_m
        for points in (s.hits, s.free_ends):
            if points and max((x - ox) ** 2 + (y - oy) ** 2 for x, y in points) > reach2:
                return "beyond_range"
        r.seqs, why = admit_seq(r.seqs, s.seq, s.run_ns, now_ns, cfg.sightings_seq_limits, ordered=False)
        return why

    def took(self, robot_id: str) -> None:
        """The ledger took a sighting `check` let through: it costs the robot one token."""
        r = self._robots.get(robot_id)
        if r is not None and r.bucket is not None:
            r.bucket.tokens -= 1.0

    def _origin(self, r: _Robot, s: Sightings) -> str | None:
        """Whether the scan's origin lies where the robot can have been (None) or not."""
        cfg = self.cfg
        i = bisect.bisect_left(r.stamps_ns, s.stamp_ns)
        near = [j for j in (i - 1, i) if 0 <= j < len(r.stamps_ns)]
        j = min(near, key=lambda k: abs(r.stamps_ns[k] - s.stamp_ns))
        dt_s = abs(r.stamps_ns[j] - s.stamp_ns) / _NS_PER_S
        if s.stamp_ns < r.stamps_ns[0] and dt_s > cfg.track_s:
            return "too_old"
        x, y = r.xy[j]
        reach_m = cfg.max_speed_mps * dt_s + cfg.origin_margin_m  # never the speed the robot claims
        if (s.origin_x_m - x) ** 2 + (s.origin_y_m - y) ** 2 > reach_m**2:
            return "origin_far"
        return None

    # ---- sightings that wait for their robot ---------------------------------------------------------
    def waits(self, why: str | None, held: Held, now_ns: int) -> bool:
        """Whether a sighting refused for `why` may wait longer for its robot's token or first pose
        (received in the same pass, or a replay that raced them); at most `hold_s` since `held.since_ns`."""
        limit_ns = int(self.cfg.hold_s * _NS_PER_S)
        return why in ("not_present", "unregistered") and now_ns - held.since_ns < limit_ns

    def hold(self, held: Held) -> Held | None:
        """Keep `held` to check again (`release`); returns the sighting pushed out to make room (refuse it:
        at most `max_held` wait), if any."""
        self._held.append(held)
        return self._held.popleft() if len(self._held) > self.cfg.max_held else None

    def release(self) -> list[Held]:
        """Every sighting held, oldest first, to check again now (none stays held)."""
        held, self._held = list(self._held), collections.deque()
        return held

    def waiting(self) -> int:
        """Sightings held now."""
        return len(self._held)


__all__ = ["REFUSALS", "EvidenceGate", "Held", "TrustConfig"]
