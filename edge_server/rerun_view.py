"""The edge server's Rerun live view: the fused map, obstacles, robot poses, routes, sightings and metrics
over time, to a spawned viewer, a served web viewer on localhost, or a saved `.rrd` recording.

Everything is logged in the map frame (metres, y up) under `world/`; `metrics/<name>` are time series.
Every call sets the `time` timeline (the stamp, ns since the epoch) and, once a map has been logged, the
`map_version` sequence, so the viewer can scrub by either.
"""

from __future__ import annotations

import logging
import os
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal
from urllib.parse import quote

import numpy as np
import numpy.typing as npt

os.environ.setdefault("RERUN_ANALYTICS", "0")  # before rerun loads: an edge server sends no telemetry

import rerun as rr
import rerun.blueprint as rrb

log = logging.getLogger(__name__)

ViewMode = Literal["spawn", "serve", "save"]
VIEW_MODES: tuple[ViewMode, ...] = ("spawn", "serve", "save")

Pose = tuple[float, float, float, float]
"""(x_m, y_m, heading_rad, radius_m) of one robot in the map frame."""

# Occupancy colours (RGB): free white, occupied black, unknown pale blue so it never reads as "half free".
_FREE_RGB = np.array([255, 255, 255], dtype=np.float64)
_OCCUPIED_RGB = np.array([0, 0, 0], dtype=np.float64)
_UNKNOWN_RGB = np.array([200, 215, 235], dtype=np.uint8)
_PALETTE = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75]],
    dtype=np.uint8,
)


def robot_color(robot_id: str) -> npt.NDArray[np.uint8]:
    """A stable RGB colour for `robot_id` (the same in every run and process)."""
    color: npt.NDArray[np.uint8] = _PALETTE[zlib.crc32(robot_id.encode()) % len(_PALETTE)]
    return color


def occupancy_rgb(grid_values: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """The (H, W, 3) uint8 picture of a map: int8 ROS values (0 free .. 100 occupied, -1 unknown) or
    float occupancy probabilities in [0, 1] (NaN unknown)."""
    grid = np.asarray(grid_values)
    if grid.ndim != 2:
        raise ValueError(f"grid_values must be (H, W), got shape {grid.shape}")
    if np.issubdtype(grid.dtype, np.floating):
        unknown = ~np.isfinite(grid)
        p = np.clip(np.nan_to_num(grid, nan=0.0), 0.0, 1.0)
    else:
        unknown = grid < 0
        p = np.clip(grid.astype(np.float64), 0.0, 100.0) / 100.0
    rgb = (1.0 - p)[..., None] * _FREE_RGB + p[..., None] * _OCCUPIED_RGB
    out: npt.NDArray[np.uint8] = np.rint(rgb).astype(np.uint8)
    out[unknown] = _UNKNOWN_RGB
    return out


def _outline(obstacle: object) -> npt.NDArray[np.float64]:
    """A closed (K+1, 2) outline of a polygon ((K, 2) vertices or an object with `.vertices`) or of an
    axis-aligned rectangle given as (x0, y0, x1, y1) in metres."""
    verts = np.asarray(getattr(obstacle, "vertices", obstacle), dtype=np.float64)
    if verts.shape == (4,):
        x0, y0, x1, y1 = verts
        verts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    if verts.ndim != 2 or verts.shape[1] != 2 or len(verts) < 2:
        raise ValueError(f"an obstacle is a rectangle (4,) or a polygon (K, 2), got shape {verts.shape}")
    return np.vstack([verts, verts[:1]])


def metric_path(name: str) -> str:
    """The entity path of metric `name` (each '/'-separated part escaped)."""
    return "metrics/" + "/".join(rr.escape_entity_path_part(p) for p in name.split("/") if p)


@dataclass(frozen=True)
class _RobotPaths:
    """The entity paths this view logs for one robot (`forget_robot` clears each of them)."""

    pose: str
    heading: str
    route: str
    sightings: str

    @classmethod
    def of(cls, robot_id: str) -> _RobotPaths:
        part = rr.escape_entity_path_part(robot_id)
        pose = f"world/robots/{part}"
        return cls(pose, f"{pose}/heading", f"world/routes/{part}", f"world/sightings/{part}")

    def all(self) -> tuple[str, ...]:
        return (self.pose, self.heading, self.route, self.sightings)


def default_blueprint() -> rrb.Blueprint:
    """The map with everything on it beside the metric plots."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="fleet"),
            rrb.TimeSeriesView(origin="metrics", name="metrics"),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RerunView:
    """A live view of the fleet in Rerun on its own RecordingStream (several can coexist in one process).

    mode "spawn" starts (or joins) a native viewer; "serve" serves the recording over gRPC with a web
    viewer (`url` is the localhost address to open; rerun 0.41 binds both servers on all interfaces and
    offers no bind address, so keep those ports firewalled); "save" writes a `.rrd` file at `path`.
    """

    def __init__(
        self,
        mode: ViewMode,
        *,
        path: str | Path | None = None,
        application_id: str = "edgefleet",
        grpc_port: int | None = None,
        web_port: int | None = None,
        open_browser: bool = False,
    ) -> None:
        if mode not in VIEW_MODES:
            raise ValueError(f"RerunView mode must be one of {VIEW_MODES}, got {mode!r}")
        if (mode == "save") != (path is not None):
            raise ValueError("RerunView needs path for mode 'save', and only then")
        self.mode = mode
        self.url: str | None = None
        self._map_version: int | None = None
        self._closed = False
        self.rec = rr.RecordingStream(application_id)
        blueprint = default_blueprint()
        if mode == "save":
            assert path is not None
            self.rec.save(Path(path), default_blueprint=blueprint)
            self.url = str(path)
        elif mode == "spawn":
            self.rec.spawn(default_blueprint=blueprint)
        else:
            grpc_url = self.rec.serve_grpc(grpc_port=grpc_port, default_blueprint=blueprint)
            port = 9090 if web_port is None else web_port
            rr.serve_web_viewer(web_port=port, open_browser=open_browser, connect_to=grpc_url)
            self.url = f"http://localhost:{port}/?url={quote(grpc_url, safe='')}"
        # The map frame has y up; Rerun's 2-D views draw y down. One flip at the root puts north up.
        self.rec.log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        log.info("rerun view (%s)%s", mode, f": {self.url}" if self.url else "")

    def _at(self, stamp_ns: int, map_version: int | None = None) -> None:
        self.rec.set_time("time", timestamp=np.datetime64(int(stamp_ns), "ns"))
        version = self._map_version if map_version is None else map_version
        if version is not None:
            self.rec.set_time("map_version", sequence=int(version))

    def log_map(
        self,
        grid_values: npt.ArrayLike,
        *,
        origin_xy: tuple[float, float],
        resolution_m: float,
        version: int,
        stamp_ns: int,
    ) -> None:
        """The fused map (H, W) as an image whose cell (col, row) covers [x0 + col·res, x0 + (col+1)·res]
        × [y0 + row·res, y0 + (row+1)·res] in the map frame; later calls default to this `version`."""
        self._map_version = int(version)
        self._at(stamp_ns)
        x0, y0 = float(origin_xy[0]), float(origin_xy[1])
        self.rec.log(
            "world/map",
            rr.Transform3D(translation=[x0, y0, 0.0], scale=[resolution_m, resolution_m, 1.0]),
            rr.Image(occupancy_rgb(grid_values), draw_order=-10.0),
        )

    def log_obstacles(
        self, obstacles: Iterable[object], *, stamp_ns: int, map_version: int | None = None
    ) -> None:
        """Obstacle outlines: polygons ((K, 2) or objects with `.vertices`) or rectangles (x0, y0, x1, y1)."""
        self._at(stamp_ns, map_version)
        strips = [_outline(o) for o in obstacles]
        self.rec.log("world/obstacles", rr.LineStrips2D(strips, radii=0.03, colors=[[220, 50, 50]]))

    def log_poses(self, poses: Mapping[str, Pose], *, stamp_ns: int, map_version: int | None = None) -> None:
        """Each robot as a disc of its radius with its id, and an arrow along its heading."""
        self._at(stamp_ns, map_version)
        for robot_id, (x_m, y_m, heading_rad, radius_m) in poses.items():
            color = robot_color(robot_id)
            paths = _RobotPaths.of(robot_id)
            self.rec.log(
                paths.pose,
                rr.Points2D(
                    [[x_m, y_m]], radii=[radius_m], colors=[color], labels=[robot_id], show_labels=True
                ),
            )
            length_m = max(1.5 * radius_m, 0.2)
            vector = [length_m * np.cos(heading_rad), length_m * np.sin(heading_rad)]
            self.rec.log(
                paths.heading,
                rr.Arrows2D(origins=[[x_m, y_m]], vectors=[vector], colors=[color], radii=0.03),
            )

    def log_routes(
        self, routes: Mapping[str, npt.ArrayLike], *, stamp_ns: int, map_version: int | None = None
    ) -> None:
        """Each robot's route, waypoints (P, 2) in metres, as a line strip in the robot's colour."""
        self._at(stamp_ns, map_version)
        for robot_id, waypoints in routes.items():
            pts = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
            self.rec.log(
                _RobotPaths.of(robot_id).route,
                rr.LineStrips2D([pts], radii=0.04, colors=[robot_color(robot_id)], draw_order=5.0),
            )

    def log_sightings(
        self, robot_id: str, hits: npt.ArrayLike, *, stamp_ns: int, map_version: int | None = None
    ) -> None:
        """Obstacle hits (N, 2) in metres that `robot_id` reported."""
        self._at(stamp_ns, map_version)
        pts = np.asarray(hits, dtype=np.float64).reshape(-1, 2)
        self.rec.log(
            _RobotPaths.of(robot_id).sightings,
            rr.Points2D(pts, radii=0.05, colors=[robot_color(robot_id)]),
        )

    def forget_robot(self, robot_id: str, *, stamp_ns: int) -> None:
        """Clear a robot that left the fleet: its pose, route and sightings."""
        self._at(stamp_ns)
        for path in _RobotPaths.of(robot_id).all():  # a flat clear on each (recursive ones are deprecated)
            self.rec.log(path, rr.Clear(recursive=False))

    def log_metrics(
        self, metrics: Mapping[str, float], *, stamp_ns: int, map_version: int | None = None
    ) -> None:
        """One time-series point per metric, at `metrics/<name>`."""
        self._at(stamp_ns, map_version)
        for name, value in metrics.items():
            self.rec.log(metric_path(name), rr.Scalars([float(value)]))

    def close(self) -> None:
        """Flush everything logged and disconnect (a saved file is complete after this)."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush(timeout_sec=5.0)  # a vanished viewer must not hang the edge's shutdown
        self.rec.disconnect()

    def __enter__(self) -> RerunView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "VIEW_MODES",
    "Pose",
    "RerunView",
    "ViewMode",
    "default_blueprint",
    "metric_path",
    "occupancy_rgb",
    "robot_color",
]
