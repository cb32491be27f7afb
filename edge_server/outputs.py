"""What the edge reports rather than commands: the metrics snapshot and its queryable, the clock
queryable, the fleet view (robot positions for robots that may not read each other's poses) and the
Rerun view."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import msgspec
import numpy as np
import numpy.typing as npt

from edge_server.fleet_state import FleetState, Radii
from edge_server.ledger import SightingLedger
from edge_server.metrics import EdgeMetrics
from shared.clock import encode_clock_reply
from shared.geometry import ConvexPolygon
from shared.maps.grid import OccupancyGrid
from shared.messages import FleetView

if TYPE_CHECKING:  # rerun loads only where a view is asked for
    from edge_server.rerun_view import RerunView


class ReportedMap(Protocol):
    """The fused map as the reports show it (edge_server.fusion.FusedMap)."""

    @property
    def version(self) -> int: ...

    @property
    def resolution_m(self) -> float: ...

    def discovered_obstacles(self) -> tuple[ConvexPolygon, ...]: ...

    def occupancy(self) -> npt.NDArray[np.int8]: ...


class EdgeOutputs:
    """Builds the edge's reports from `state` and its parts; the queryables answer on transport threads
    and read only the last encoded snapshot (refreshed by `refresh_metrics` on the loop thread) and the
    clock."""

    def __init__(
        self,
        state: FleetState,
        *,
        edge_id: str,
        metrics: EdgeMetrics,
        ledger: SightingLedger,
        fusion: ReportedMap,
        grid: OccupancyGrid,
        radii: Radii,
        fleet_max_age_s: float,
        clock_ns: Callable[[], int],
        view: RerunView | None = None,
    ) -> None:
        self._state = state
        self._edge_id = edge_id
        self._metrics = metrics
        self._ledger = ledger
        self._fusion = fusion
        self._grid = grid
        self._radii = radii
        self._fleet_max_age_ns = int(fleet_max_age_s * 1e9)
        self._clock_ns = clock_ns
        self._view = view
        self._metrics_blob = msgspec.msgpack.encode({})
        self._viewed_map_version = -1

    def snapshot(self, now: int) -> dict[str, Any]:
        """The metrics snapshot (`EdgeMetrics.snapshot`) plus the fleet and plan state, plain types only;
        "clock" holds each robot's reported {"offset_ns", "rtt_ns"} (edge clock − robot clock);
        "sightings_duplicate" counts sightings refused as copies, "sightings_recovered" those taken late
        (replayed after an outage), "sightings_fetches" the repairs asked of the robots' caches, and
        "sightings" is the per-robot `SightingLedger.snapshot`."""
        state = self._state
        snap = self._metrics.snapshot(now)
        snap["edge"] = {
            "edge_id": self._edge_id,
            "term": state.term,
            "map_version": self._fusion.version,
            "role": "active" if state.active else "standby",
            "edges_alive": sorted(state.edges_alive),
        }
        snap["fleet"] = {
            "alive": sorted(state.registry.alive_ids()),
            "known": sorted(state.registry.known_ids()),
            "discovered_obstacles": len(self._fusion.discovered_obstacles()),
        }
        snap["plans"] = {
            rid: {
                "goal_id": p.goal.goal_id if p.goal else "",
                "goals_reached": p.goals_reached,
                "route_seq": p.seq,
                "route_map_version": p.route_map_version,
                "failures": p.failures,
            }
            for rid, p in sorted(state.plans.items())
        }
        snap["clock"] = {
            rid: {"offset_ns": offset, "rtt_ns": rtt}
            for rid, (offset, rtt) in sorted(state.clock_offsets.items())
        }
        snap["sightings_duplicate"] = self._ledger.duplicate
        snap["sightings_recovered"] = self._ledger.recovered
        snap["sightings_fetches"] = self._ledger.fetches
        snap["sightings"] = self._ledger.snapshot()
        return snap

    def fleet_view(self, now: int) -> FleetView:
        """The alive robots' latest positions and radii; robots without a pose received in the last
        `fleet_max_age_s` are left out (their position is no longer known)."""
        robots = []
        for rid in sorted(self._state.registry.alive_ids()):
            rec = self._state.registry.peek(rid)
            if rec is None or rec.pose is None or rec.pose_received_ns is None:
                continue
            if now - rec.pose_received_ns > self._fleet_max_age_ns:
                continue
            p = rec.pose
            robots.append((rid, p.x_m, p.y_m, p.heading_rad, self._radii(rid)))
        return FleetView(stamp_ns=now, robots=robots)

    def refresh_metrics(self, now: int) -> None:
        """Encode the snapshot the metrics queryable answers with, and log the Rerun view."""
        self._metrics_blob = msgspec.msgpack.encode(self.snapshot(now))
        self.log_view(now)

    def serve_clock(self, key: str, payload: bytes) -> bytes:
        """A clock ping (shared.clock): when it arrived and when it is answered, on the edge's clock."""
        t1_ns = self._clock_ns()
        return encode_clock_reply(t1_ns, self._clock_ns())

    def serve_metrics(self, key: str, payload: bytes) -> bytes:
        return self._metrics_blob

    def log_view(self, now: int) -> None:
        """Log the map (when its version changed), poses, routes and headline metrics to the Rerun view."""
        v = self._view
        if v is None:
            return
        state, fusion = self._state, self._fusion
        poses = {}
        for rid in state.registry.alive_ids():
            rec = state.registry.peek(rid)
            if rec is not None and rec.pose is not None:
                radius_m = state.plans[rid].radius_m if rid in state.plans else self._radii.default_m
                poses[rid] = (rec.pose.x_m, rec.pose.y_m, rec.pose.heading_rad, radius_m)
        if fusion.version != self._viewed_map_version:
            self._viewed_map_version = fusion.version
            v.log_map(
                fusion.occupancy(),
                origin_xy=(self._grid.origin_x_m, self._grid.origin_y_m),
                resolution_m=fusion.resolution_m,
                version=fusion.version,
                stamp_ns=now,
            )
            v.log_obstacles(fusion.discovered_obstacles(), stamp_ns=now)
        v.log_poses(poses, stamp_ns=now)
        v.log_routes(
            {rid: p.waypoints for rid, p in state.plans.items() if p.waypoints is not None}, stamp_ns=now
        )
        snap = self._metrics.snapshot(now)
        figures = {
            "pose_age_p99_s": snap["pose_age_s"]["p99"],
            "plan_time_p50_s": snap["plan_time_s"]["p50"],
            "sighting_to_route_p99_s": snap["sighting_to_route_s"]["robot"]["p99"],
            "uplink_bytes_per_s": snap["total"]["bytes_per_s"],
            "rejected_total": snap["rejected_total"],
        }
        v.log_metrics({k: float(x) for k, x in figures.items() if x is not None}, stamp_ns=now)


__all__ = ["EdgeOutputs", "ReportedMap"]
