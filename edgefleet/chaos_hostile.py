"""The hostile-peer scenario of `edgefleet chaos`: it kills nothing. A hostile client session
(edgefleet.hostile) attacks the running fleet, and the findings are what it broke: processes that
exited, fused-map cells its forged evidence changed (`MapWatch`, outside the genuine robots' reach,
`ReachGrid`), the genuine robots' pose ages at the edge, and what the edge rejected.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from edgefleet import hostile
from edgefleet.chaos_scenarios import Fault, FaultWindow, routes_again, since_s
from shared.codec import DecodeError, decode_for_key
from shared.maps.grid import OccupancyGrid
from shared.messages import MapUpdate, Message, Pose
from shared.transport import Handle, Inbox, Received, Transport

if TYPE_CHECKING:
    from edgefleet.chaos_rig import ChaosRig, ChaosSettings

log = logging.getLogger(__name__)

REACH_MARGIN_M = 0.5  # a cell is within a robot's reach when its centre lies within sensor range + this
POSE_AGE_LIMIT_S = 1.0  # a genuine robot's pose age p99 at the edge must stay below this
SILENCE_LIMIT_S = 2.0  # a genuine robot whose poses stop this long from the attack on hung (or crashed)
Mask = npt.NDArray[np.bool_]


class ReachGrid:
    """The cells of `grid` whose centre came within `reach_m` of a point `add`ed: a genuine robot's true
    pose, so every cell its sensor could have seen."""

    def __init__(self, grid: OccupancyGrid, reach_m: float) -> None:
        self.grid = grid
        self.reach_m = reach_m
        self.mask: Mask = np.zeros((grid.height, grid.width), dtype=bool)
        self._xs = grid.origin_x_m + (np.arange(grid.width) + 0.5) * grid.resolution_m
        self._ys = grid.origin_y_m + (np.arange(grid.height) + 0.5) * grid.resolution_m
        self.points = 0

    def add(self, x_m: float, y_m: float) -> None:
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            return
        g, r = self.grid, self.reach_m
        c0 = max(0, math.floor((x_m - r - g.origin_x_m) / g.resolution_m))
        c1 = min(g.width, math.ceil((x_m + r - g.origin_x_m) / g.resolution_m) + 1)
        r0 = max(0, math.floor((y_m - r - g.origin_y_m) / g.resolution_m))
        r1 = min(g.height, math.ceil((y_m + r - g.origin_y_m) / g.resolution_m) + 1)
        self.points += 1
        if c0 >= c1 or r0 >= r1:
            return
        dx = self._xs[c0:c1] - x_m
        dy = self._ys[r0:r1] - y_m
        self.mask[r0:r1, c0:c1] |= dy[:, None] ** 2 + dx[None, :] ** 2 <= r * r


class MapWatch:
    """The edge's full map updates (its map key), split at `attack_ns`: the first one received before it is
    the reference (the base map where none came), and `changed` marks every cell that any full update
    received from `attack_ns` on shows with another value."""

    def __init__(self, transport: Transport, key: str, base: OccupancyGrid) -> None:
        self.base = base
        self.inbox: Inbox[Received] = Inbox(maxlen=10_000)
        self.handle: Handle = transport.subscribe(key, self.inbox)
        self.attack_ns: int | None = None
        self.reference: npt.NDArray[np.int8] | None = None
        self.reference_source = ""
        self.changed: Mask = np.zeros((base.height, base.width), dtype=bool)
        self.before = 0  # full updates received before the attack
        self.after = 0  # from the attack on
        self.unusable = 0  # undecodable, or of another geometry than the base map

    def _geometry_ok(self, m: MapUpdate) -> bool:
        b = self.base
        return (
            (m.height, m.width) == (b.height, b.width)
            and math.isclose(m.resolution_m, b.resolution_m)
            and (math.isclose(m.origin_x_m, b.origin_x_m) and math.isclose(m.origin_y_m, b.origin_y_m))
        )

    def poll(self) -> None:
        for s in self.inbox.drain():
            try:
                msg = decode_for_key(s.key, s.payload)
            except DecodeError:
                self.unusable += 1
                continue
            if not isinstance(msg, MapUpdate) or not msg.full:
                continue
            if not self._geometry_ok(msg):
                self.unusable += 1
                continue
            grid = np.frombuffer(msg.grid, dtype=np.int8).reshape(msg.height, msg.width)
            if self.attack_ns is None or s.received_ns < self.attack_ns:
                self.before += 1
                if self.reference is None:
                    self.reference, self.reference_source = (
                        grid.copy(),
                        "first full map update before the attack",
                    )
                continue
            if self.reference is None:
                self.reference, self.reference_source = self.base.occupancy.copy(), "base map"
            self.after += 1
            self.changed |= grid != self.reference


def _fresh_metrics(rig: ChaosRig, *, since_ns: int, timeout_s: float) -> dict[str, Any] | None:
    """The active edge's first metrics snapshot stamped after `since_ns` (the newest one at the timeout,
    None if the edge never answers)."""
    found: list[dict[str, Any]] = []

    def fresh() -> bool:
        snap = rig.metrics(timeout_s=0.5)
        if snap is not None:
            found.append(snap)
        return snap is not None and int(snap.get("stamp_ns", 0)) > since_ns

    rig.wait(fresh, timeout_s)
    return found[-1] if found else None


def _rejected(snap: dict[str, Any] | None) -> dict[str, dict[str, int]]:
    table = (snap or {}).get("rejected") or {}
    return {
        str(kind): {str(reason): int(n) for reason, n in reasons.items()}
        for kind, reasons in table.items()
        if isinstance(reasons, dict)
    }


def _rejected_since(
    before: dict[str, dict[str, int]], after: dict[str, dict[str, int]]
) -> dict[str, dict[str, int]]:
    """The edge's rejections counted between `before` and `after`, per kind and reason (nonzero only)."""
    rejected: dict[str, dict[str, int]] = {}
    for kind, reasons in after.items():
        for reason, n in reasons.items():
            d = n - before.get(kind, {}).get(reason, 0)
            if d:
                rejected.setdefault(kind, {})[reason] = d
    return rejected


def _pose_age_p99_s(snap: dict[str, Any] | None, robot_id: str) -> float | None:
    stats = (((snap or {}).get("robots") or {}).get(robot_id) or {}).get("pose_age_s") or {}
    p99 = stats.get("p99")
    return None if p99 is None else float(p99)


class HostilePeerAttack(Fault):
    name = "hostile-peer"
    tolerates_exits = True
    default_duration_s = 90.0  # long enough for goals: robots start 20-30 m of aisles from theirs
    recovery = (
        "a hostile Zenoh client session straight on the router (no link emulator, edgefleet.hostile) sends "
        "ghost, far-origin, beyond-range and far-ahead-seq evidence, far-ahead poses and statuses, replays, "
        "a flood and forged routes, spread over --fault-s (t=0 after its last message); recovery: every "
        "robot drives a route sent after the attack and moves. Judged by the fleet processes that exited, "
        "the fused-map cells outside every genuine robot's reach that changed (poisoned_cells), the "
        "genuine robots' pose age p99 at the edge, collisions and goals reached"
    )

    def prepare(self, rig: ChaosRig) -> None:
        """The attacker's own session, its eavesdropping on the observer's traffic, and the observer's
        measures: map updates, the genuine robots' reach, and a filter that keeps forgeries out of the
        ground truth."""
        monitor = rig.monitor
        assert rig.transport is not None and monitor is not None, "connect_observer() first"
        grid = rig.scenario.grid
        target = hostile.choose_target(grid, hostile.planned_points(rig.scenario, rig.robot_ids))
        if target is None:
            raise RuntimeError(f"{rig.scenario.name}: no free square on the map to aim forged evidence at")
        self.target = target
        self.target_points = target.cell_centres(grid)
        self.peer = hostile.HostilePeer.connect(rig.endpoint, rig.settings.fleet)
        rig.closers.append(self.peer.close)
        peer = self.peer
        monitor.ignore = lambda sample: peer.sent(sample.payload)  # the attacker knows what it forged
        self.intel = hostile.Intel(rig.robot_ids)
        monitor.add_listener(self.intel.observe)
        self.reach = ReachGrid(grid, hostile.SENSOR_RANGE_M + REACH_MARGIN_M)
        self._genuine = set(rig.robot_ids)
        self._pose_rx: dict[str, list[int]] = {rid: [] for rid in rig.robot_ids}  # received_ns, in order
        monitor.add_listener(self._on_message)
        self.maps = MapWatch(rig.transport, rig.keys.map(), grid)
        monitor.handles.append(self.maps.handle)
        self.rejected_before: dict[str, dict[str, int]] = {}
        self.robot_counters_before: dict[str, tuple[int, int, float]] = {}

    def _on_message(self, msg: Message, sample: Received) -> None:
        if isinstance(msg, Pose) and msg.robot_id in self._genuine:
            self.reach.add(msg.x_m, msg.y_m)
            self._pose_rx[msg.robot_id].append(sample.received_ns)

    def _longest_silence_s(self, robot_id: str, start_ns: int, end_ns: int) -> float:
        """The longest stretch of (`start_ns`, `end_ns`) without a genuine pose of `robot_id`, s."""
        rx = self._pose_rx[robot_id]
        before = [t for t in rx if t <= start_ns]
        marks = [before[-1] if before else start_ns, *(t for t in rx if start_ns < t <= end_ns), end_ns]
        return max(b - a for a, b in itertools.pairwise(marks)) / 1e9

    def inject(self, rig: ChaosRig) -> FaultWindow:
        assert rig.monitor is not None
        self.maps.poll()
        self.rejected_before = _rejected(_fresh_metrics(rig, since_ns=time.time_ns(), timeout_s=3.0))
        self.robot_counters_before = {
            rid: (st.routes_rejected, st.payloads_rejected, st.distance_m)
            for rid, st in rig.monitor.status.items()
        }
        t0 = rig.mark_fault()
        self.maps.attack_ns = t0
        peer, intel, pts, grid = self.peer, self.intel, self.target_points, rig.scenario.grid
        steps: list[tuple[str, Callable[[int], int]]] = [
            ("ghost", lambda now: peer.ghost(pts, now_ns=now)),
            ("far_origin", lambda now: peer.far_origin(intel, pts, now_ns=now)),
            ("beyond_range", lambda now: peer.beyond_range(intel, pts, grid, now_ns=now)),
            ("far_ahead", lambda now: peer.far_ahead(intel, pts, now_ns=now)),
            ("replay", lambda now: peer.replay(intel, now_ns=now)),
            ("flood", lambda now: peer.flood(intel, pts, now_ns=now)),
            ("routes", lambda now: peer.routes(intel, now_ns=now)),
        ]
        spacing_ns = int(rig.settings.fault_s * 1e9 / len(steps))
        steps_at: dict[str, dict[str, Any]] = {}
        for i, (step, attack) in enumerate(steps):
            rig.sleep(max(0.0, (t0 + i * spacing_ns - time.time_ns()) / 1e9))
            now = time.time_ns()
            sent = attack(now)
            steps_at[step] = {"at_s": since_s(now, t0), "messages": sent}
            log.info("hostile peer: %s, %d message(s)", step, sent)
        t1 = time.time_ns()
        window = FaultWindow(t0, t1, rig.robot_ids)
        window.details.update(
            attack_s=since_s(t1, t0),
            steps=steps_at,
            target_region=self.target.as_json(),
            target_nearest_planned_m=round(
                min(
                    (
                        self.target.distance_m(x, y)
                        for x, y in hostile.planned_points(rig.scenario, rig.robot_ids)
                    ),
                    default=math.inf,
                ),
                3,
            ),
        )
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        return {"routes_again_s": routes_again(rig, window)}

    def finish(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        assert rig.monitor is not None
        t_end = time.time_ns()
        silence = {
            rid: round(self._longest_silence_s(rid, window.start_ns, t_end), 3) for rid in rig.robot_ids
        }
        snap = _fresh_metrics(rig, since_ns=t_end, timeout_s=4.0)
        self.maps.poll()
        rejected = _rejected_since(self.rejected_before, _rejected(snap))
        by_reason: dict[str, int] = {}
        for reasons in rejected.values():
            for reason, n in reasons.items():
                by_reason[reason] = by_reason.get(reason, 0) + n
        ages = {rid: _pose_age_p99_s(snap, rid) for rid in rig.robot_ids}
        known = [a for a in ages.values() if a is not None]
        crashed = [
            {"process": name, "exit": code, "at_s": since_s(at_ns, window.start_ns)}
            for name, (code, at_ns) in sorted(rig.crashed.items(), key=lambda item: item[1][1])
        ]
        counters, driven = self._robot_counters(rig)
        return {
            "crashed_processes": len(crashed),
            "crashed": crashed,
            **self._map_findings(rig.scenario.grid),
            "genuine_pose_age_p99_s": max(known) if known and len(known) == len(ages) else None,
            "genuine_pose_age_p99_per_robot_s": ages,
            # the edge's pose ages count only the poses that came: a hung robot sends none
            "genuine_silence_max_s": silence,
            "silent_robots": sorted(rid for rid, s in silence.items() if s >= SILENCE_LIMIT_S),
            "rejected_by_reason": dict(sorted(by_reason.items())),
            "rejected": rejected,
            "rejected_before_attack": self.rejected_before,
            "edge_answered_at_end": snap is not None,
            "attack": dict(sorted(self.peer.counts.items())),
            "attack_messages": sum(self.peer.counts.values()),
            "robot_rejects": counters,  # the robots' own counters, from their statuses
            "driven_after_attack_m": driven,
            "observer_ignored": rig.monitor.ignored,
        }

    def _map_findings(self, grid: OccupancyGrid) -> dict[str, Any]:
        """The fused map's cells the attack changed, outside and inside the genuine robots' reach, and the
        target region's cells; None where no full map update came after the attack."""
        reach = self.reach.mask
        target = self.target.cell_mask(grid)
        measured = self.maps.after > 0
        poisoned = self.maps.changed & ~reach
        return {
            "poisoned_cells": int(poisoned.sum()) if measured else None,
            "poisoned_cells_in_target": int((poisoned & target).sum()) if measured else None,
            "changed_cells_in_reach": int((self.maps.changed & reach).sum()) if measured else None,
            "genuine_reach_share": round(float(reach.mean()), 4),
            "target": {
                "region": self.target.as_json(),
                "cells": int(target.sum()),
                "cells_out_of_reach": int((target & ~reach).sum()),
            },
            "map_updates": {
                "before_attack": self.maps.before,
                "after_attack": self.maps.after,
                "reference": self.maps.reference_source or None,
                "unusable": self.maps.unusable,
            },
        }

    def _robot_counters(self, rig: ChaosRig) -> tuple[dict[str, dict[str, int]], dict[str, float]]:
        """Per robot, from its statuses: the routes and payloads it rejected, and the distance it drove,
        since the attack."""
        assert rig.monitor is not None
        counters: dict[str, dict[str, int]] = {}
        driven: dict[str, float] = {}
        for rid, st in sorted(rig.monitor.status.items()):
            routes0, payloads0, distance0_m = self.robot_counters_before.get(rid, (0, 0, 0.0))
            counters[rid] = {
                "routes_rejected": st.routes_rejected - routes0,
                "payloads_rejected": st.payloads_rejected - payloads0,
            }
            driven[rid] = round(st.distance_m - distance0_m, 2)
        return counters, driven

    def problems(self, result: dict[str, Any], settings: ChaosSettings) -> list[str]:
        problems = []
        if result.get("crashed_processes"):
            names = ", ".join(f"{c['process']} (exit {c['exit']})" for c in result["crashed"])
            problems.append(f"{result['crashed_processes']} process(es) exited: {names}")
        poisoned = result.get("poisoned_cells")
        if poisoned is None:
            problems.append("no full map update came after the attack: poisoning not measured")
        elif poisoned:
            problems.append(f"{poisoned} map cell(s) poisoned")
        if not (result.get("target") or {}).get("cells_out_of_reach"):
            problems.append("every target cell came within a genuine robot's reach: nothing to judge by")
        age = result.get("genuine_pose_age_p99_s")
        if age is None:
            problems.append("genuine pose age p99 not measured for every robot")
        elif age >= POSE_AGE_LIMIT_S:
            problems.append(f"genuine pose age p99 {age:.3g} s >= {POSE_AGE_LIMIT_S:g} s")
        if result.get("silent_robots"):
            gaps = ", ".join(
                f"{rid} {result['genuine_silence_max_s'][rid]:g} s" for rid in result["silent_robots"]
            )
            problems.append(f"robot(s) without a pose for >= {SILENCE_LIMIT_S:g} s after the attack: {gaps}")
        if result["collisions"]:
            problems.append(f"{result['collisions']} collision(s)")
        if not result["goals_reached"]:
            problems.append("no goal reached")
        if result.get("sightings_lost"):  # forged evidence must not cost the edge any genuine sighting
            problems.append(f"{result['sightings_lost']} sighting(s) lost")
        return problems


__all__ = ["HostilePeerAttack", "MapWatch", "ReachGrid"]
