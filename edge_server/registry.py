"""The edge's fleet registry: which robots are present, their latest pose and status, and the
appeared / disappeared events the server reacts to (planning for a new robot, releasing a lost one's
stations and routes).

Presence comes from liveliness tokens only (docs/design.md: keep presence from the liveliness subscriber's
samples). A robot is alive from its token's appearance to its disappearance.

Poses and statuses before the token ("alive-pending"): a pose or status from a robot whose token the
edge has not seen (yet) is kept but does not make the robot alive: the record has `alive=False` and
`pending=True`, the robot is not in `alive_ids()`, and no event fires. When its token appears, the robot
becomes alive with the pose it already sent, so the planner need not wait for the next pose. The token
decides because a pose alone may be a late sample of a robot that has just gone, and a robot without a
token is not being watched for loss. The number of records is bounded (`max_records`): data from an
unknown robot beyond it is rejected, and a new token beyond it evicts the oldest record of a robot
without a token (gone or pending; `evicted` counts them), so neither a flood of ids nor tokens that come
and go under fresh ids can grow the registry without limit. Only live tokens can push it past the bound.

Ordering: poses (and, separately, statuses) of one robot are accepted only with a `seq` greater than the
last accepted one of the same run (`run_ns`, the robot process's start) and no further ahead than the
robot can have counted (shared.seqrun); an older or repeated seq ("old"), a jump
("seq_jump") or another run while the current one is alive ("other_run") is refused, and `on_pose`
returns a false `Verdict` naming why. A robot process that restarts counts its seq from 1 again, so the
runs are forgotten at every presence transition (appearance and disappearance of the token); data held
from before the token's appearance stays in the record. The price is that one pose delayed across a
transition may be accepted out of order.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import logging
from dataclasses import dataclass
from typing import Final, Literal

from edge_server.trust import TrustConfig
from shared.messages import Pose, Status
from shared.seqrun import SeqRun, admit_seq

log = logging.getLogger(__name__)

PresenceKind = Literal["appeared", "disappeared"]


@dataclass(frozen=True)
class PresenceEvent:
    """A robot's token appeared or disappeared at `stamp_ns` (the edge's clock)."""

    kind: PresenceKind
    robot_id: str
    stamp_ns: int


@dataclass(frozen=True)
class Verdict:
    """What the registry made of a pose or status: true when taken, else `refusal` says why ("old",
    "seq_jump", "other_run": edge_server.trust; "registry_full")."""

    refusal: str | None = None

    def __bool__(self) -> bool:
        return self.refusal is None


_TAKEN: Final = Verdict()


@dataclass
class RobotRecord:
    """What the edge knows about one robot. `record()` hands out copies, `peek()` the record itself."""

    robot_id: str
    alive: bool = False
    pending: bool = False
    """Data arrived but its token has not (see the module docstring)."""
    appeared_ns: int | None = None
    """When its token last appeared (None: never)."""
    disappeared_ns: int | None = None
    """When its token last disappeared (None: never)."""
    pose: Pose | None = None
    pose_received_ns: int | None = None
    status: Status | None = None
    status_received_ns: int | None = None
    poses_rejected: int = 0
    statuses_rejected: int = 0
    _pose_run: SeqRun | None = dataclasses.field(default=None, repr=False)
    _status_run: SeqRun | None = dataclasses.field(default=None, repr=False)


class FleetRegistry:
    """Presence, poses and statuses of the fleet's robots (module docstring for the rules)."""

    def __init__(
        self, *, max_records: int = 4096, max_events: int = 4096, trust: TrustConfig | None = None
    ) -> None:
        if max_records < 1 or max_events < 1:
            raise ValueError(f"max_records and max_events must be >= 1, got {max_records}, {max_events}")
        self.max_records = max_records
        self.trust = trust or TrustConfig()
        self._robots: dict[str, RobotRecord] = {}
        # undrained events are kept up to max_events (the oldest go first): a reader may never drain
        self._events: collections.deque[PresenceEvent] = collections.deque(maxlen=max_events)
        self.evicted = 0
        """Records of robots without a token dropped to make room for a new token."""

    def _get_or_create(self, robot_id: str) -> RobotRecord | None:
        rec = self._robots.get(robot_id)
        if rec is None:
            if len(self._robots) >= self.max_records:
                return None
            rec = RobotRecord(robot_id)
            self._robots[robot_id] = rec
        return rec

    def on_presence(self, robot_id: str, alive: bool, now_ns: int) -> None:
        """A liveliness sample: the robot's token appeared (`alive`) or disappeared. Repeated samples
        of the current state change nothing; a token always gets a record, evicting the oldest record
        without a token when the registry is full (past `max_records` only when every robot is alive)."""
        rec = self._robots.get(robot_id)
        if rec is None:
            if not alive:
                return
            if len(self._robots) >= self.max_records:
                self._evict_one()
            rec = RobotRecord(robot_id)
            self._robots[robot_id] = rec
        if alive == rec.alive:
            return
        rec.alive = alive
        rec.pending = False
        if alive:
            rec.appeared_ns = now_ns
        else:
            rec.disappeared_ns = now_ns
        # A restarted robot counts from seq 1 again: the next pose and status start its run.
        rec._pose_run = None
        rec._status_run = None
        kind: PresenceKind = "appeared" if alive else "disappeared"
        self._events.append(PresenceEvent(kind, robot_id, now_ns))
        log.info("robot %s %s", robot_id, kind)

    def _evict_one(self) -> None:
        """Drop the oldest record (in creation order) of a robot without a token, if there is one."""
        victim = next((rid for rid, rec in self._robots.items() if not rec.alive), None)
        if victim is not None:
            del self._robots[victim]
            self.evicted += 1

    def __len__(self) -> int:
        """The number of records."""
        return len(self._robots)

    def __contains__(self, robot_id: object) -> bool:
        """Whether the registry holds a record of `robot_id` (data from an unknown robot is dropped when
        it is full)."""
        return robot_id in self._robots

    def on_pose(self, pose: Pose, received_ns: int, *, now_ns: int | None = None) -> Verdict:
        """Keep `pose` as the robot's latest; a false Verdict (and counted) if its seq is refused. `now_ns`:
        the clock its seq's rate is judged on (default `received_ns`)."""
        rec = self._get_or_create(pose.robot_id)
        if rec is None:
            return Verdict("registry_full")
        at_ns = received_ns if now_ns is None else now_ns
        rec._pose_run, why = admit_seq(rec._pose_run, pose.seq, pose.run_ns, at_ns, self.trust.seq_limits)
        if why is not None:
            rec.poses_rejected += 1
            return Verdict(why)
        rec.pose = pose
        rec.pose_received_ns = received_ns
        rec.pending = not rec.alive
        return _TAKEN

    def on_status(self, status: Status, received_ns: int, *, now_ns: int | None = None) -> Verdict:
        """Keep `status` as the robot's latest; a false Verdict (and counted) if its seq is refused (`now_ns`
        as for `on_pose`)."""
        rec = self._get_or_create(status.robot_id)
        if rec is None:
            return Verdict("registry_full")
        at_ns = received_ns if now_ns is None else now_ns
        rec._status_run, why = admit_seq(
            rec._status_run, status.seq, status.run_ns, at_ns, self.trust.seq_limits
        )
        if why is not None:
            rec.statuses_rejected += 1
            return Verdict(why)
        rec.status = status
        rec.status_received_ns = received_ns
        rec.pending = not rec.alive
        return _TAKEN

    def alive_ids(self) -> list[str]:
        """The ids of the robots whose token is present, sorted."""
        return sorted(r for r, rec in self._robots.items() if rec.alive)

    def known_ids(self) -> list[str]:
        """The ids of every robot with a record (alive, pending or gone), sorted."""
        return sorted(self._robots)

    def record(self, robot_id: str) -> RobotRecord:
        """A copy of the robot's record; KeyError if the edge never heard of it."""
        return copy.copy(self._robots[robot_id])  # shallow, as dataclasses.replace, and a few times faster

    def peek(self, robot_id: str) -> RobotRecord | None:
        """The robot's record itself, not a copy (None if the edge never heard of it): for the edge's
        own loop, which reads a field or two of every robot per pass. Never change it: only the
        registry's `on_*` methods do."""
        return self._robots.get(robot_id)

    def alive_positions(self) -> list[tuple[str, float, float]]:
        """(robot_id, x_m, y_m) of every robot whose token is present and whose pose is known, by id."""
        return [
            (rid, rec.pose.x_m, rec.pose.y_m)
            for rid, rec in sorted(self._robots.items())
            if rec.alive and rec.pose is not None
        ]

    def drain_events(self) -> list[PresenceEvent]:
        """The presence events since the last call (at most `max_events`, the newest), oldest first."""
        events = list(self._events)
        self._events.clear()
        return events
