"""The observer's recording of one `edgefleet measure` run: `RunRecording`, fed the samples of its
subscription to every per-robot key, keeps payload counts, latencies and the ground-truth tracking
deviation for the run's report (edgefleet.measure_aggregate). Plain data in, plain data out: the
subscription itself is edgefleet.measure's."""

from __future__ import annotations

import collections
from collections.abc import Sequence
from typing import Any

import numpy as np

from edge_server.routes import polyline_project
from shared.codec import DecodeError, decode_for_key
from shared.messages import Pose, Route, Status

DOWNLINK_TOPICS = frozenset({"route", "cmd", "goal"})
"""Per-robot topics that flow edge → robot; the others flow robot → edge, except `EDGE_SIDE_TOPICS`."""
EDGE_SIDE_TOPICS = {"central": frozenset({"sightings"})}
"""Per mode, per-robot topics published on the edge's side (central mode: the controller host turns the
scans into sightings), which never cross a robot's link."""

SAMPLE_KINDS = ("pose_latency_s", "route_age_s", "lateral_dev_m", "route_dev_m")
"""Raw samples a recording keeps per robot: one-way pose latency, route age (s); distance of the true
pose to the followed route while tracking, and while doing anything but standing (idle, holding,
arrived), recovery and avoidance included (m)."""
_STANDING = frozenset({"idle", "holding", "arrived"})
_MAX_ROUTES_KEPT = 32  # per robot: the routes a status may still name


class RunRecording:
    """What the observer records of one run from the samples of every per-robot key (`add`): payload
    counts per robot and topic, one-way pose latency (receipt − stamp: robots and observer share this
    host's clock), the route ages robots report (`Status.route_age_ns`, each route once), and each true
    pose's distance to the route its robot reports following while it is tracking (ground truth of the
    tracking deviation). Only what arrives after `start_window` is counted."""

    def __init__(self, robot_ids: Sequence[str]) -> None:
        self.ids = frozenset(robot_ids)
        self.counts: dict[str, dict[str, list[int]]] = {rid: {} for rid in robot_ids}
        self.samples: dict[str, dict[str, list[float]]] = {
            name: {rid: [] for rid in robot_ids} for name in SAMPLE_KINDS
        }
        self.mode_counts: dict[str, collections.Counter[str]] = {
            rid: collections.Counter() for rid in robot_ids
        }
        self.routes: dict[str, collections.OrderedDict[int, np.ndarray]] = {
            rid: collections.OrderedDict() for rid in robot_ids
        }
        self.status: dict[str, Status] = {}
        self.seen_pose: set[str] = set()
        self.seen_downlink: set[str] = set()
        self.undecodable = 0
        self._last_route_age_seq: dict[str, int] = {}
        self.recording = False

    def start_window(self) -> None:
        """Count from now on (routes and statuses seen so far stay known)."""
        for rid in self.ids:
            self.counts[rid] = {}
            for per_robot in self.samples.values():
                per_robot[rid].clear()
            self.mode_counts[rid].clear()
        self.recording = True

    def ready(self) -> bool:
        """Whether every robot has published a pose and been sent a route or a wheel command."""
        return self.ids <= self.seen_pose and self.ids <= self.seen_downlink

    def add(self, key: str, payload: bytes, received_ns: int) -> None:
        """One sample of `edgefleet/<fleet>/robot/<id>/<topic>`, received at `received_ns`."""
        rid, topic = key.rsplit("/", 2)[-2:]
        if rid not in self.ids:
            return
        if self.recording:
            c = self.counts[rid].setdefault(topic, [0, 0])
            c[0] += 1
            c[1] += len(payload)
        if topic in DOWNLINK_TOPICS - {"route"}:
            self.seen_downlink.add(rid)
        if topic not in ("pose", "status", "route"):
            return
        try:
            msg = decode_for_key(key, payload)
        except DecodeError:
            self.undecodable += 1
            return
        match msg:
            case Route():
                self.seen_downlink.add(rid)
                routes = self.routes[rid]
                routes[msg.seq] = np.asarray(msg.waypoints, dtype=float).reshape(-1, 2)
                while len(routes) > _MAX_ROUTES_KEPT:
                    routes.popitem(last=False)
            case Status():
                self.status[rid] = msg
                if msg.route_age_ns >= 0 and self._last_route_age_seq.get(rid) != msg.route_seq:
                    self._last_route_age_seq[rid] = msg.route_seq
                    if self.recording:
                        self.samples["route_age_s"][rid].append(msg.route_age_ns / 1e9)
            case Pose():
                self.seen_pose.add(rid)
                if self.recording:
                    self._on_pose(rid, msg, received_ns)

    def _on_pose(self, rid: str, pose: Pose, received_ns: int) -> None:
        self.samples["pose_latency_s"][rid].append((received_ns - pose.stamp_ns) / 1e9)
        status = self.status.get(rid)
        self.mode_counts[rid][status.mode if status is not None else "unknown"] += 1
        if status is None or status.mode in _STANDING:
            return
        routes = self.routes[rid]
        route = routes.get(status.route_seq)
        if route is None and routes:  # its status names a route not seen (yet): the newest one
            route = next(reversed(routes.values()))
        if route is not None and len(route):
            dev_m = polyline_project(route, (pose.x_m, pose.y_m))[0]
            self.samples["route_dev_m"][rid].append(dev_m)
            if status.mode == "tracking":
                self.samples["lateral_dev_m"][rid].append(dev_m)

    def raw(self) -> dict[str, Any]:
        """The recording's part of a raw run: "topics", "samples" and "modes" (edgefleet.measure_report)."""
        return {
            "topics": {
                rid: {t: {"messages": c[0], "bytes": c[1]} for t, c in sorted(by.items())}
                for rid, by in sorted(self.counts.items())
            },
            "samples": self.samples,
            "modes": {rid: dict(sorted(c.items())) for rid, c in sorted(self.mode_counts.items())},
        }


__all__ = ["DOWNLINK_TOPICS", "EDGE_SIDE_TOPICS", "SAMPLE_KINDS", "RunRecording"]
