"""The edge's traffic and latency counters: what the robot/edge split costs, per robot and per key.

Fed by the edge's loop: every received payload (`on_message`) and sent one (`on_sent`), every rejected one
(`on_reject`), pose ages (`on_pose`, `on_pose_age`), planning ticks (`on_plan`), and sighting-to-route
latencies from both ends (`on_sighting_to_route` / `on_status`, from `Status.route_latency_ns`: the
robot's view, cause stamp to route receipt; `on_cause_to_publish`: the edge's view, cause stamp to
publication), and goal-to-route latencies the same way (`on_goal_to_route`, `on_goal_to_publish`: a
route a new goal caused, from the goal's stamp). Rates are over a sliding window of `window_s` seconds
kept in buckets of `bucket_s`; distributions keep the newest `max_samples` samples each. Per-robot tables hold
at most `max_robots` robot ids and the reject table at most `max_reject_causes` (key kind, reason) pairs:
what arrives beyond them is counted in aggregate rows (`OTHER`), so memory is bounded whatever ids robots
or attackers send. Times in are integer nanoseconds; `snapshot` reports seconds. Counters only: which
sightings the edge holds is the sightings ledger's (edge_server.ledger).
"""

from __future__ import annotations

import collections
import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from edge_server.metric_stats import Histogram, SampleWindow
from shared.messages import Pose, Status

log = logging.getLogger(__name__)

_NS_PER_S = 1e9
OTHER = "(other)"
"""The robot id (and reject cause) that traffic and rejects beyond the tables' caps are counted under; not a
valid robot id, so it never collides with one."""


@dataclass
class _Traffic:
    """Totals and windowed buckets [bucket index, messages, bytes] of one (robot, key kind)."""

    first_ns: int
    messages: int = 0
    bytes: int = 0
    buckets: collections.deque[list[int]] = field(default_factory=collections.deque)


class EdgeMetrics:
    """Counters and distributions of the edge (module docstring)."""

    def __init__(
        self,
        *,
        window_s: float = 5.0,
        bucket_s: float = 0.25,
        max_samples: int = 2048,
        max_robots: int = 4096,
        max_reject_causes: int = 256,
    ) -> None:
        if not (math.isfinite(window_s) and window_s > 0 and 0 < bucket_s <= window_s):
            raise ValueError(f"need 0 < bucket_s <= window_s, got {bucket_s}, {window_s}")
        if max_robots < 1 or max_reject_causes < 1:
            raise ValueError(
                f"need max_robots, max_reject_causes >= 1, got {max_robots}, {max_reject_causes}"
            )
        self.max_robots = max_robots
        self.max_reject_causes = max_reject_causes
        self._robot_ids: set[str] = set()  # the ids the per-robot tables track (at most max_robots)
        self.window_s = float(window_s)
        self.bucket_ns = int(bucket_s * _NS_PER_S)
        self._n_buckets = math.ceil(window_s / bucket_s)
        self.max_samples = max_samples
        self._traffic: dict[tuple[str, str], _Traffic] = {}
        self._pose_age: dict[str, SampleWindow] = {}
        self._pose_age_all = SampleWindow(max_samples)
        self._pose_age_hist = Histogram()  # every pose ever, for the percentiles of a whole run
        self._plan_time = SampleWindow(max_samples)
        self._plan_batch = SampleWindow(max_samples)
        self._plan_fast = SampleWindow(max_samples)
        self._quick_time = SampleWindow(max_samples)
        self._quick_batch = SampleWindow(max_samples)
        self._latency_robot = SampleWindow(max_samples)
        self._latency_edge = SampleWindow(max_samples)
        self._goal_latency_robot = SampleWindow(max_samples)
        self._goal_latency_edge = SampleWindow(max_samples)
        self._last_reported_route: dict[str, int] = {}
        self._rejected: dict[tuple[str, str], int] = {}
        self.deadlock_resolutions: dict[str, int] = {"detour": 0, "yield": 0, "released": 0}
        self.latest_ns = 0
        """The newest time any feed reported (`log_summary`'s default clock)."""

    # ---- feeding ---------------------------------------------------------------------------------
    def on_message(self, robot_id: str, key_kind: str, payload_bytes: int, received_ns: int) -> None:
        """One payload of `payload_bytes` received on a key of `key_kind` (e.g. "pose") for a robot."""
        row = (robot_id if self._tracked(robot_id) else OTHER, key_kind)
        t = self._traffic.get(row)
        if t is None:
            t = self._traffic[row] = _Traffic(first_ns=received_ns)
        self.latest_ns = max(self.latest_ns, received_ns)
        t.messages += 1
        t.bytes += payload_bytes
        bucket = received_ns // self.bucket_ns
        if t.buckets and t.buckets[-1][0] >= bucket:  # same bucket (or a clock step back)
            t.buckets[-1][1] += 1
            t.buckets[-1][2] += payload_bytes
        else:
            t.buckets.append([bucket, 1, payload_bytes])
        self._trim(t, bucket)

    def on_sent(self, robot_id: str, key_kind: str, payload_bytes: int, sent_ns: int) -> None:
        """One payload the edge sent to a robot (e.g. "route"). Counted in the same tables as received
        ones: the key kinds of the two directions differ."""
        self.on_message(robot_id, key_kind, payload_bytes, sent_ns)

    def _tracked(self, robot_id: str) -> bool:
        """Whether the per-robot tables keep `robot_id` (it has a row, or there is room for one)."""
        if robot_id in self._robot_ids:
            return True
        if len(self._robot_ids) >= self.max_robots:
            return False
        self._robot_ids.add(robot_id)
        return True

    def _trim(self, t: _Traffic, now_bucket: int) -> None:
        while t.buckets and t.buckets[0][0] <= now_bucket - self._n_buckets:
            t.buckets.popleft()

    def on_pose_age(self, robot_id: str, age_ns: int) -> None:
        """A pose's age at the edge, received_ns - pose.stamp_ns (negative under clock skew)."""
        if self._tracked(robot_id):
            window = self._pose_age.get(robot_id)
            if window is None:
                window = self._pose_age[robot_id] = SampleWindow(self.max_samples)
            window.add(age_ns / _NS_PER_S)
        self._pose_age_all.add(age_ns / _NS_PER_S)
        self._pose_age_hist.add(age_ns / _NS_PER_S)

    def on_pose(self, pose: Pose, received_ns: int) -> None:
        """The age of an accepted pose at the edge."""
        self.latest_ns = max(self.latest_ns, received_ns)
        self.on_pose_age(pose.robot_id, received_ns - pose.stamp_ns)

    def on_status(self, status: Status) -> None:
        """The sighting-to-route latency an accepted status reports (see `on_sighting_to_route`)."""
        self.on_sighting_to_route(status.robot_id, status.route_latency_ns, route_seq=status.route_seq)

    def on_resolution(self, kind: str) -> None:
        """The deadlock resolver (edge_server.deadlock) sent a blocked robot a "detour", made one
        "yield", or "released" one from its hold."""
        self.deadlock_resolutions[kind] = self.deadlock_resolutions.get(kind, 0) + 1

    def on_plan(self, n_requests: int, duration_s: float, fast_s: float | None = None) -> None:
        """One planning tick that solved `n_requests` routes in `duration_s` seconds; `fast_s`: the time
        of its fast stage, where the planner has one (`tiered`: the exact shortest paths, before the
        separation checks and the refinement)."""
        self._plan_time.add(duration_s)
        self._plan_batch.add(n_requests)
        if fast_s is not None:
            self._plan_fast.add(fast_s)

    def on_quick(self, n_problems: int, duration_s: float) -> None:
        """One call of the quick planner (a new goal's or a blocked route's route at once, in the loop)
        that solved `n_problems` in `duration_s` seconds."""
        self._quick_time.add(duration_s)
        self._quick_batch.add(n_problems)

    def on_sighting_to_route(self, robot_id: str, latency_ns: int, *, route_seq: int | None = None) -> None:
        """A sighting-to-route latency a robot reported (`Status.route_latency_ns`: cause stamp to route
        receipt). Statuses repeat the last route's value: with `route_seq`, each route counts once per
        robot. Negative values (-1: no route yet) are ignored."""
        if latency_ns < 0:
            return
        if route_seq is not None and self._tracked(robot_id):
            if self._last_reported_route.get(robot_id) == route_seq:
                return
            self._last_reported_route[robot_id] = route_seq
        self._latency_robot.add(latency_ns / _NS_PER_S)

    def on_cause_to_publish(self, robot_id: str, latency_ns: int) -> None:
        """The edge's side of the latency: a route published `latency_ns` after its cause's stamp."""
        self._latency_edge.add(latency_ns / _NS_PER_S)

    def on_goal_to_route(self, robot_id: str, latency_ns: int) -> None:
        """A goal-to-route latency a robot reported (`Status.route_latency_ns` of a route a new goal
        caused: the goal's stamp to route receipt), once per route (the caller's `route_receipt`).
        Negative values (-1: no route yet) are ignored."""
        if latency_ns >= 0:
            self._goal_latency_robot.add(latency_ns / _NS_PER_S)

    def on_goal_to_publish(self, robot_id: str, latency_ns: int) -> None:
        """The edge's side of the goal-to-route latency: a route published `latency_ns` after the stamp
        of the goal that caused it."""
        self._goal_latency_edge.add(latency_ns / _NS_PER_S)

    def on_reject(self, key_kind: str, reason: str, *, detail: str = "") -> None:
        """A payload dropped for `reason` on a key of `key_kind`; logs once per new (kind, reason). Causes
        beyond `max_reject_causes` are counted under (OTHER, OTHER)."""
        cause = (key_kind, reason)
        if cause not in self._rejected and len(self._rejected) >= self.max_reject_causes:
            cause = (OTHER, OTHER)
        n = self._rejected.get(cause, 0)
        if n == 0:
            log.warning("rejected a %s message: %s%s", key_kind, reason, f" ({detail})" if detail else "")
        self._rejected[cause] = n + 1

    # ---- reading ---------------------------------------------------------------------------------
    def _rates(self, t: _Traffic, now_ns: int) -> tuple[float, float]:
        now_bucket = now_ns // self.bucket_ns
        self._trim(t, now_bucket)
        msgs = sum(b[1] for b in t.buckets)
        nbytes = sum(b[2] for b in t.buckets)
        # Until a whole window has passed since the first message, divide by the time seen so far.
        seen_s = (now_ns - t.first_ns) / _NS_PER_S
        span_s = min(self.window_s, max(seen_s, self.bucket_ns / _NS_PER_S))
        return msgs / span_s, nbytes / span_s

    @staticmethod
    def _sum_traffic(rows: Iterable[dict[str, Any]]) -> dict[str, Any]:
        total: dict[str, Any] = {"messages": 0, "bytes": 0, "messages_per_s": 0.0, "bytes_per_s": 0.0}
        for row in rows:
            for k in total:
                total[k] += row[k]
        return total

    def rejected_total(self) -> int:
        return sum(self._rejected.values())

    def sizes(self) -> dict[str, int]:
        """Entries in each table that grows with the robots seen (for checks that memory stays bounded)."""
        return {
            "robot_ids": len(self._robot_ids),
            "traffic": len(self._traffic),
            "pose_age": len(self._pose_age),
            "last_reported_route": len(self._last_reported_route),
            "rejected": len(self._rejected),
        }

    def snapshot(self, now_ns: int) -> dict[str, Any]:
        """All metrics as plain types (str keys, int, float, None), JSON- and msgpack-able. Layout::

            {
              "stamp_ns": int, "window_s": float,
              "robots": {robot_id: {
                  "traffic": {key_kind: {"messages": int, "bytes": int,          # totals
                                         "messages_per_s": float, "bytes_per_s": float}},  # windowed
                  "pose_age_s": STATS}},
              "keys": {key_kind: {same four fields, summed over robots}},
              "total": {same four fields, summed over everything},
              "pose_age_s": STATS,                     # all robots together
              "pose_age_hist": {"bin_s": float, "counts": [[bin, count], ...]},  # every pose ever
              "plan_time_s": STATS, "plan_batch": STATS,   # per planning tick
              "plan_fast_s": STATS,  # per planning tick, its fast stage (`tiered`'s exact paths)
              "quick_time_s": STATS, "quick_batch": STATS,  # per call of the quick planner (goals, repairs)
              "sighting_to_route_s": {"robot": STATS,  # cause stamp -> route received (robot clock)
                                      "edge": STATS},  # cause stamp -> route published (edge clock)
              "goal_to_route_s": {"robot": STATS,  # goal stamp -> route received (robot clock)
                                  "edge": STATS},  # goal stamp -> route published (edge clock)
              "rejected": {key_kind: {reason: int}}, "rejected_total": int,
              "deadlock_resolutions": {"detour": int, "yield": int, "released": int},
            }

        STATS is {"count", "window", "p50", "p90", "p99", "max", "mean"} (`SampleWindow.stats`).
        """
        robots: dict[str, dict[str, Any]] = {}
        keys: dict[str, list[dict[str, Any]]] = {}
        for (robot_id, kind), t in sorted(self._traffic.items()):
            mps, bps = self._rates(t, now_ns)
            row = {"messages": t.messages, "bytes": t.bytes, "messages_per_s": mps, "bytes_per_s": bps}
            robots.setdefault(robot_id, {"traffic": {}})["traffic"][kind] = row
            keys.setdefault(kind, []).append(row)
        for robot_id, window in self._pose_age.items():
            robots.setdefault(robot_id, {"traffic": {}})["pose_age_s"] = window.stats()
        empty = SampleWindow(1).stats()
        for entry in robots.values():
            entry.setdefault("pose_age_s", empty)
        rejected: dict[str, dict[str, int]] = {}
        for (kind, reason), n in sorted(self._rejected.items()):
            rejected.setdefault(kind, {})[reason] = n
        return {
            "stamp_ns": int(now_ns),
            "window_s": self.window_s,
            "robots": dict(sorted(robots.items())),
            "keys": {k: self._sum_traffic(rows) for k, rows in keys.items()},
            "total": self._sum_traffic(row for rows in keys.values() for row in rows),
            "pose_age_s": self._pose_age_all.stats(),
            "pose_age_hist": {"bin_s": self._pose_age_hist.bin_s, "counts": self._pose_age_hist.counts()},
            "plan_time_s": self._plan_time.stats(),
            "plan_batch": self._plan_batch.stats(),
            "plan_fast_s": self._plan_fast.stats(),
            "quick_time_s": self._quick_time.stats(),
            "quick_batch": self._quick_batch.stats(),
            "sighting_to_route_s": {"robot": self._latency_robot.stats(), "edge": self._latency_edge.stats()},
            "goal_to_route_s": {
                "robot": self._goal_latency_robot.stats(),
                "edge": self._goal_latency_edge.stats(),
            },
            "rejected": rejected,
            "rejected_total": self.rejected_total(),
            "deadlock_resolutions": dict(self.deadlock_resolutions),
        }

    def log_summary(self, now_ns: int | None = None) -> str:
        """Log (INFO) and return one line: robots, traffic rates, pose age, plan time, sighting- and
        goal-to-route latency, rejects.
        Rates are at `now_ns`, by default the newest time fed in (`latest_ns`)."""
        snap = self.snapshot(self.latest_ns if now_ns is None else now_ns)

        def ms(stats: dict[str, Any], p: str) -> str:
            v = stats[p]
            return "-" if v is None else f"{v * 1e3:.1f}"

        total = snap["total"]
        latency = snap["sighting_to_route_s"]
        goal = snap["goal_to_route_s"]
        line = (
            f"robots={len(snap['robots'])} in={total['messages_per_s']:.1f} msg/s "
            f"{total['bytes_per_s'] / 1024:.1f} KiB/s "
            f"pose_age_ms p50={ms(snap['pose_age_s'], 'p50')} p99={ms(snap['pose_age_s'], 'p99')} "
            f"plan_ms p50={ms(snap['plan_time_s'], 'p50')} p99={ms(snap['plan_time_s'], 'p99')} "
            f"sighting_to_route_ms p50={ms(latency['robot'], 'p50')} p99={ms(latency['robot'], 'p99')} "
            f"edge_p99={ms(latency['edge'], 'p99')} "
            f"goal_to_route_ms p99={ms(goal['robot'], 'p99')} "
            f"rejected={snap['rejected_total']}"
        )
        log.info("metrics: %s", line)
        return line
