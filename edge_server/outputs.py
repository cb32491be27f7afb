"""What the edge reports rather than commands: the metrics snapshot and its queryable, the clock
queryable, the fleet view (robot positions for robots that may not read each other's poses) and the
Rerun view."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import msgspec

from shared.clock import encode_clock_reply
from shared.messages import FleetView

if TYPE_CHECKING:
    from edge_server.server import EdgeServer


class EdgeOutputs:
    """Builds `edge`'s reports from its state; the queryables answer on transport threads and read only
    the last encoded snapshot (refreshed by `refresh_metrics` on the loop thread) and the clock."""

    def __init__(self, edge: EdgeServer) -> None:
        self.edge = edge
        self._metrics_blob = msgspec.msgpack.encode({})
        self._viewed_map_version = -1

    def snapshot(self, now: int) -> dict[str, Any]:
        """The metrics snapshot (`EdgeMetrics.snapshot`) plus the fleet and plan state, plain types only;
        "clock" holds each robot's reported {"offset_ns", "rtt_ns"} (edge clock − robot clock);
        "sightings_duplicate" counts sightings refused as copies, "sightings_recovered" those taken late
        (replayed after an outage), "sightings_fetches" the repairs asked of the robots' caches, and
        "sightings" is the per-robot `SightingLedger.snapshot`."""
        edge = self.edge
        snap = edge.metrics.snapshot(now)
        snap["edge"] = {
            "edge_id": edge.cfg.edge_id,
            "term": edge.term,
            "map_version": edge.fusion.version,
            "role": "active" if edge.active else "standby",
            "edges_alive": sorted(edge.edges_alive),
        }
        snap["fleet"] = {
            "alive": sorted(edge.registry.alive_ids()),
            "known": sorted(edge.registry.known_ids()),
            "discovered_obstacles": len(edge.fusion.discovered_obstacles()),
        }
        snap["plans"] = {
            rid: {
                "goal_id": p.goal.goal_id if p.goal else "",
                "goals_reached": p.goals_reached,
                "route_seq": p.seq,
                "route_map_version": p.route_map_version,
                "failures": p.failures,
            }
            for rid, p in sorted(edge.plans.items())
        }
        snap["clock"] = {
            rid: {"offset_ns": offset, "rtt_ns": rtt}
            for rid, (offset, rtt) in sorted(edge.clock_offsets.items())
        }
        snap["sightings_duplicate"] = edge.metrics.sightings.duplicate
        snap["sightings_recovered"] = edge.metrics.sightings.recovered
        snap["sightings_fetches"] = edge.metrics.sightings.fetches
        snap["sightings"] = edge.metrics.sightings.snapshot()
        return snap

    def fleet_view(self, now: int) -> FleetView:
        """The alive robots' latest positions and radii; robots without a pose received in the last
        `fleet_max_age_s` are left out (their position is no longer known)."""
        edge = self.edge
        max_age_ns = int(edge.cfg.fleet_max_age_s * 1e9)
        robots = []
        for rid in sorted(edge.registry.alive_ids()):
            rec = edge.peek(rid)
            if rec is None or rec.pose is None or rec.pose_received_ns is None:
                continue
            if now - rec.pose_received_ns > max_age_ns:
                continue
            p = rec.pose
            robots.append((rid, p.x_m, p.y_m, p.heading_rad, edge.radius(rid)))
        return FleetView(stamp_ns=now, robots=robots)

    def refresh_metrics(self, now: int) -> None:
        """Encode the snapshot the metrics queryable answers with, and log the Rerun view."""
        self._metrics_blob = msgspec.msgpack.encode(self.snapshot(now))
        self.log_view(now)

    def serve_clock(self, key: str, payload: bytes) -> bytes:
        """A clock ping (shared.clock): when it arrived and when it is answered, on the edge's clock."""
        t1_ns = self.edge.clock_ns()
        return encode_clock_reply(t1_ns, self.edge.clock_ns())

    def serve_metrics(self, key: str, payload: bytes) -> bytes:
        return self._metrics_blob

    def log_view(self, now: int) -> None:
        """Log the map (when its version changed), poses, routes and headline metrics to the Rerun view."""
        edge = self.edge
        if edge.view is None:
            return
        v = edge.view
        poses = {}
        for rid in edge.registry.alive_ids():
            rec = edge.peek(rid)
            if rec is not None and rec.pose is not None:
                poses[rid] = (
                    rec.pose.x_m,
                    rec.pose.y_m,
                    rec.pose.heading_rad,
                    edge.plans[rid].radius_m if rid in edge.plans else edge.radius_m,
                )
        if edge.fusion.version != self._viewed_map_version:
            self._viewed_map_version = edge.fusion.version
            grid = edge.scenario.grid
            v.log_map(
                edge.fusion.occupancy(),
                origin_xy=(grid.origin_x_m, grid.origin_y_m),
                resolution_m=edge.fusion.resolution_m,
                version=edge.fusion.version,
                stamp_ns=now,
            )
            v.log_obstacles(edge.fusion.discovered_obstacles(), stamp_ns=now)
        v.log_poses(poses, stamp_ns=now)
        v.log_routes(
            {rid: p.waypoints for rid, p in edge.plans.items() if p.waypoints is not None}, stamp_ns=now
        )
        snap = edge.metrics.snapshot(now)
        figures = {
            "pose_age_p99_s": snap["pose_age_s"]["p99"],
            "plan_time_p50_s": snap["plan_time_s"]["p50"],
            "sighting_to_route_p99_s": snap["sighting_to_route_s"]["robot"]["p99"],
            "uplink_bytes_per_s": snap["total"]["bytes_per_s"],
            "rejected_total": snap["rejected_total"],
        }
        v.log_metrics({k: float(x) for k, x in figures.items() if x is not None}, stamp_ns=now)


__all__ = ["EdgeOutputs"]
