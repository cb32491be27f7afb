"""What `edgefleet bench throughput` measures of a running fleet, from the robots' true poses and statuses
(the simulated robots publish ground truth) and the edge's routes, as the observer receives them.

Pure logic, fed by the observer's FleetMonitor (`on_message`) and sampled on its poll (`sample`):

- **Gaps.** At each sample every robot's latest pose is carried forward to the sample's instant along its
  heading at its speed (poses come at 10 Hz: 5 cm apart at 0.5 m/s), and the gap between two discs is
  their centres' distance less both radii. The closest gap of each sample makes the distribution (min,
  p1); a pair whose gap falls under the safety distance is a near miss (counted when it enters, with
  hysteresis: it must clear the distance by `rearm_m` to count again), under zero a collision.
- **Time shares.** Every robot's current mode (its latest status: a status comes at each mode change)
  is charged the time between samples: moving (tracking, recovering, approaching), holding, avoiding,
  waiting for a route (idle, arrived).
- **Tasks.** A task starts with the first status that names a new goal and ends with the status whose
  `goals_reached` counts it; its goal's position is the last waypoint of a route for it. Its free-flow
  time (computed after the run, `free_flow_s`) is the exact shortest path from where the task started at
  the nominal speed, plus the turns at the nominal turn rate. A leg to a parking spot (where a robot
  waits for a free station) is no task: it counts in `parking_legs`.
- **Latency.** The first route for a goal that carries a cause stamp answers the goal: its arrival here
  (where the robots' routes arrive too, through the same router) less the goal's stamp is a goal→route
  latency. A later route for the same goal with a stamp not seen before answers a replan: a map change
  (stamped with the sighting that made it) or a pose the edge found blocked or off its route (stamped
  with that pose). The two are not told apart here: a robot stamps its pose and its sightings of one
  tick alike, and the robots of one process share their ticks. The edge knows each route's cause;
  sighting→route comes from its metrics (benchmarks.throughput). Only the first route with a given
  stamp counts (one planned again on a newer map answers the same cause); refined and re-sent routes
  carry no stamp.
- **Deadlocks.** A robot with an unreached goal that stays within `deadlock_m` of where it was
  `deadlock_s` ago is in a deadlock, from that moment `deadlock_s` back until it moves `deadlock_m` from
  there or its goal changes; each episode counts once, with its length (one still open at the end
  counts with its length so far).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from shared.messages import Message, Pose, Route, Status

S_NS = 1_000_000_000
MODE_GROUPS: dict[str, str] = {
    "tracking": "moving",
    "recovering": "moving",
    "approaching": "moving",
    "holding": "holding",
    "avoiding": "avoiding",
    "idle": "waiting",
    "arrived": "waiting",
}
SHARES = ("moving", "holding", "avoiding", "waiting")
_SITES = 40  # the longest deadlocks the summary describes (where, towards what, next to whom)
_FRESH_NS = 500_000_000  # a pose older than this at a sample is not carried forward


@dataclass
class Task:
    """One goal of one robot: from the status that first named it to the one that counted it reached."""

    robot_id: str
    goal_id: str
    start_ns: int
    start_xy: tuple[float, float]
    start_heading_rad: float
    end_ns: int | None = None
    goal_xy: tuple[float, float] | None = None

    @property
    def duration_s(self) -> float | None:
        return None if self.end_ns is None else (self.end_ns - self.start_ns) / S_NS


@dataclass
class _Stall:
    """Where a robot with a goal was since when; `open_since_ns`: the deadlock it is in (0: none)."""

    xy: tuple[float, float]
    since_ns: int
    open_since_ns: int = 0
    nearest: tuple[str, float] | None = None  # the closest other robot and gap when the deadlock began


@dataclass
class _Robot:
    pose: Pose | None = None
    status: Status | None = None
    task: Task | None = None
    goals_reached: int | None = None
    stall: _Stall | None = None


@dataclass
class WatchConfig:
    safety_m: float = 0.3
    rearm_m: float = 0.05
    deadlock_m: float = 0.5
    deadlock_s: float = 30.0


@dataclass
class ThroughputWatch:
    """The observer's bookkeeping (module docstring). `radii`: robot id -> body radius (m)."""

    radii: dict[str, float]
    default_radius_m: float = 0.25
    cfg: WatchConfig = field(default_factory=WatchConfig)
    parking: tuple[tuple[float, float], ...] = ()  # spots where robots wait: a leg to one is no task
    robots: dict[str, _Robot] = field(default_factory=dict)
    tasks: list[Task] = field(default_factory=list)
    parking_legs: int = 0
    goal_xy: dict[tuple[str, str], tuple[float, float]] = field(default_factory=dict)
    closest_gaps_m: list[float] = field(default_factory=list)
    mode_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(SHARES, 0.0))
    near_misses: int = 0
    collisions: int = 0
    deadlocks_s: list[float] = field(default_factory=list)
    deadlock_sites: list[dict[str, Any]] = field(default_factory=list)
    max_lateral_dev_m: float = 0.0
    goal_latency_s: list[float] = field(default_factory=list)
    replan_latency_s: list[float] = field(default_factory=list)
    _causes_seen: set[tuple[str, int]] = field(default_factory=set)
    _near: set[tuple[str, str]] = field(default_factory=set)
    _touching: set[tuple[str, str]] = field(default_factory=set)
    _last_sample_ns: int | None = None
    _measuring: bool = False
    _start_ns: int = 0

    # ---- input ---------------------------------------------------------------------------------------
    def start(self, now_ns: int) -> None:
        """From `now_ns` on samples count (before, messages only keep the robots' latest state); a
        latency counts when its cause came after it (not the start-up's first goals)."""
        self._measuring = True
        self._start_ns = now_ns

    def on_message(self, msg: Message, sample: object = None) -> None:
        match msg:
            case Pose():
                self._robot(msg.robot_id).pose = msg
            case Status():
                self._on_status(msg)
            case Route() if msg.goal_id and msg.waypoints:
                self._on_route(msg, getattr(sample, "received_ns", None))
            case _:
                pass

    def _on_route(self, route: Route, received_ns: int | None) -> None:
        key = (route.robot_id, route.goal_id)
        first = key not in self.goal_xy
        x, y = route.waypoints[-1]
        self.goal_xy[key] = (float(x), float(y))
        cause = (route.robot_id, route.cause_stamp_ns)
        if route.cause_stamp_ns <= 0 or cause in self._causes_seen:
            return  # unmeasured, or a later route answering the same cause (a replan on a newer map)
        self._causes_seen.add(cause)
        if self._measuring and received_ns is not None and route.cause_stamp_ns >= self._start_ns:
            latency_s = (received_ns - route.cause_stamp_ns) / S_NS
            (self.goal_latency_s if first else self.replan_latency_s).append(latency_s)

    def _parks(self, goal_xy: tuple[float, float] | None) -> bool:
        """Whether the goal is a parking spot (to 1 cm)."""
        if goal_xy is None:
            return False
        return any(abs(goal_xy[0] - x) + abs(goal_xy[1] - y) < 0.01 for x, y in self.parking)

    def _robot(self, rid: str) -> _Robot:
        return self.robots.setdefault(rid, _Robot())

    def _on_status(self, s: Status) -> None:
        r = self._robot(s.robot_id)
        r.status = s
        if self._measuring:
            self.max_lateral_dev_m = max(self.max_lateral_dev_m, s.max_lateral_dev_m)
        reached_one = r.goals_reached is not None and s.goals_reached > r.goals_reached
        r.goals_reached = s.goals_reached
        if reached_one and r.task is not None and r.task.end_ns is None:
            r.task.end_ns = s.stamp_ns
            r.task.goal_xy = self.goal_xy.get((s.robot_id, r.task.goal_id))
            if self._measuring and self._parks(r.task.goal_xy):
                self.parking_legs += 1
            elif self._measuring:
                self.tasks.append(r.task)
        if s.goal_id and (r.task is None or r.task.goal_id != s.goal_id) and r.pose is not None:
            p = r.pose
            r.task = Task(s.robot_id, s.goal_id, s.stamp_ns, (p.x_m, p.y_m), p.heading_rad)
            r.stall = None

    # ---- sampling ------------------------------------------------------------------------------------
    def sample(self, now_ns: int) -> None:
        """Gaps, time shares and deadlocks at `now_ns` (the robots' clock: the stamps' newest)."""
        if not self._measuring:
            self._last_sample_ns = now_ns
            return
        dt_s = 0.0 if self._last_sample_ns is None else max(0, now_ns - self._last_sample_ns) / S_NS
        self._last_sample_ns = now_ns
        for r in self.robots.values():
            if r.status is not None:
                self.mode_s[MODE_GROUPS.get(r.status.mode, "waiting")] += dt_s
        self._gaps(now_ns)
        for rid, r in self.robots.items():
            self._stall(rid, r, now_ns)

    def _gaps(self, now_ns: int) -> None:
        ids, xy, rad = [], [], []
        for rid, r in self.robots.items():
            p = r.pose
            if p is None or now_ns - p.stamp_ns > _FRESH_NS:
                continue
            ahead_m = p.speed_mps * max(0, now_ns - p.stamp_ns) / S_NS
            ids.append(rid)
            xy.append((p.x_m + ahead_m * math.cos(p.heading_rad), p.y_m + ahead_m * math.sin(p.heading_rad)))
            rad.append(self.radii.get(rid, self.default_radius_m))
        if len(ids) < 2:
            return
        pts, radius = np.asarray(xy), np.asarray(rad)
        a, b = np.triu_indices(len(ids), k=1)
        gaps = np.hypot(*(pts[a] - pts[b]).T) - radius[a] - radius[b]
        self.closest_gaps_m.append(float(gaps.min()))
        armed_within = self.cfg.safety_m + self.cfg.rearm_m
        close = set()
        for k in np.flatnonzero(gaps < armed_within).tolist():
            pair = (ids[a[k]], ids[b[k]]) if ids[a[k]] < ids[b[k]] else (ids[b[k]], ids[a[k]])
            close.add(pair)
            self._pair(pair, float(gaps[k]))
        seen = set(ids)  # a pair with a robot missing from this sample keeps its state
        for kept in (self._near, self._touching):
            kept -= {pair for pair in kept if pair[0] in seen and pair[1] in seen and pair not in close}

    def _pair(self, pair: tuple[str, str], gap_m: float) -> None:
        if gap_m < self.cfg.safety_m and pair not in self._near:
            self._near.add(pair)
            self.near_misses += 1
        if gap_m < 0.0 and pair not in self._touching:
            self._touching.add(pair)
            self.collisions += 1
        elif gap_m >= self.cfg.rearm_m:
            self._touching.discard(pair)

    def _stall(self, rid: str, r: _Robot, now_ns: int) -> None:
        p, task = r.pose, r.task
        if p is None or task is None or task.end_ns is not None:
            self._close_stall(r, now_ns)
            return
        if r.stall is None:
            r.stall = _Stall((p.x_m, p.y_m), now_ns)
            return
        st = r.stall
        if math.dist(st.xy, (p.x_m, p.y_m)) >= self.cfg.deadlock_m:
            self._close_stall(r, now_ns)
            r.stall = _Stall((p.x_m, p.y_m), now_ns)
        elif not st.open_since_ns and now_ns - st.since_ns >= self.cfg.deadlock_s * S_NS:
            st.open_since_ns = st.since_ns
            st.nearest = self._nearest(rid, p)

    def _nearest(self, rid: str, p: Pose) -> tuple[str, float] | None:
        """The other robot closest to `p` and the gap between their discs."""
        best: tuple[str, float] | None = None
        own = self.radii.get(rid, self.default_radius_m)
        for other, r in self.robots.items():
            if other == rid or r.pose is None:
                continue
            gap = math.dist((p.x_m, p.y_m), (r.pose.x_m, r.pose.y_m)) - own
            gap -= self.radii.get(other, self.default_radius_m)
            if best is None or gap < best[1]:
                best = (other, gap)
        return best

    def _close_stall(self, r: _Robot, now_ns: int) -> None:
        st = r.stall
        if st is not None and st.open_since_ns:
            length_s = (now_ns - st.open_since_ns) / S_NS
            self.deadlocks_s.append(length_s)
            task = r.task
            goal = None if task is None else self.goal_xy.get((task.robot_id, task.goal_id))
            self.deadlock_sites.append(
                {
                    "robot": None if task is None else task.robot_id,
                    "length_s": round(length_s, 1),
                    "xy": [round(v, 2) for v in st.xy],
                    "goal_xy": None if goal is None else [round(v, 2) for v in goal],
                    "nearest": None if st.nearest is None else [st.nearest[0], round(st.nearest[1], 3)],
                    "mode": None if r.status is None else r.status.mode,
                }
            )
        r.stall = None

    def finish(self, now_ns: int) -> None:
        """Close the deadlocks still open at the end (with their length so far)."""
        for r in self.robots.values():
            self._close_stall(r, now_ns)

    # ---- results -------------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        gaps = np.asarray(self.closest_gaps_m)
        total = sum(self.mode_s.values())
        return {
            "tasks": len(self.tasks),
            "parking_legs": self.parking_legs,
            "min_gap_m": float(gaps.min()) if gaps.size else None,
            "p1_gap_m": float(np.percentile(gaps, 1)) if gaps.size else None,
            "gap_samples": int(gaps.size),
            "near_misses": self.near_misses,
            "collisions": self.collisions,
            "deadlocks": len(self.deadlocks_s),
            "longest_deadlock_s": max(self.deadlocks_s, default=0.0),
            "deadlocks_over_60s": sum(1 for d in self.deadlocks_s if d > 60.0),
            "deadlock_sites": sorted(self.deadlock_sites, key=lambda d: -d["length_s"])[:_SITES],
            "time_shares": {k: (v / total if total > 0 else None) for k, v in self.mode_s.items()},
            "max_lateral_dev_m": self.max_lateral_dev_m,
            **_latency("goal_to_route", self.goal_latency_s),
            **_latency("replan_to_route", self.replan_latency_s),
        }


def _latency(name: str, samples: list[float]) -> dict[str, Any]:
    a = np.asarray(samples)
    return {
        f"{name}_p50_s": float(np.percentile(a, 50)) if a.size else None,
        f"{name}_p99_s": float(np.percentile(a, 99)) if a.size else None,
        f"{name}_max_s": float(a.max()) if a.size else None,
        f"{name}_count": int(a.size),
    }


def turn_angles_rad(heading_rad: float, waypoints: npt.ArrayLike) -> float:
    """The turning a path asks for: from `heading_rad` onto its first leg, then at every vertex."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    legs = np.diff(w, axis=0)
    legs = legs[np.hypot(*legs.T) > 1e-9]
    if len(legs) == 0:
        return 0.0
    bearings = np.concatenate([[heading_rad], np.arctan2(legs[:, 1], legs[:, 0])])
    turns = np.angle(np.exp(1j * np.diff(bearings)))
    return float(np.abs(turns).sum())


__all__ = ["MODE_GROUPS", "SHARES", "Task", "ThroughputWatch", "WatchConfig", "turn_angles_rad"]
