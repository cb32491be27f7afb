"""The fused occupancy map: all robots' sightings as log-odds evidence on one grid over the base map.

Evidence model. Each cell holds a log-odds value L (0: no evidence). A scan adds `hit_logodds` to the
cells of its hit points and `miss_logodds` (negative) to the cells its beams cross before the hit (or up
to the free end); within one scan a cell counts once, and a hit beats a miss. L is clamped to
[`min_logodds`, `max_logodds`]. `update(now_ns)` first moves every L towards 0 by `decay_logodds_per_s`
times the time elapsed (linear decay), so evidence that no robot confirms again fades: an obstacle
seen to saturation and then never again stops counting after
(max_logodds - release_logodds) / decay_logodds_per_s seconds, and one that robots see again is kept
because fresh hits outweigh the decay.

Discovered obstacles. A cell becomes a discovered obstacle when L >= `occupied_logodds` and the base map
says free there, and stays one until L falls below `release_logodds` (hysteresis: at 50 robots, cells at
a pallet's edge that L crosses both ways made a new map version several times a second). Base-map
obstacles are the prior: they stay obstacles whatever robots report, and unknown
base cells stay unknown (the planner treats them as blocked); neither takes any evidence, so their L
stays 0. The set of discovered cells is versioned: `version` starts at 1 and grows by one on every
`update` that changes the set, and that `update` returns the change (`MapChange`: its version, the area
it newly blocked, the sighting that caused it), which is what the edge replans on. The discovered cells
are kept as rectangles per tile (`tiles.TiledRectangles`), recomputed only in the tiles a change
touched, and handed to the planner as `PlanningWorld.extra_obstacles`.

Resolution. By default the fused grid is the base grid's; with another `resolution_m` it covers the
same area (edge_server.fusion.basemap). Which cells a scan hits and frees: edge_server.fusion.frame;
the parameters: edge_server.fusion.config; the saved state: edge_server.fusion.state.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from edge_server.fusion.basemap import resampled_base
from edge_server.fusion.config import FusionConfig
from edge_server.fusion.frame import GridFrame, origin_in_map, scan_cells
from edge_server.fusion.state import FusionState, unpack_state
from edge_server.fusion.tiles import Tile, TiledRectangles
from edge_server.planning.world import PlanningWorld
from shared.geometry import ConvexPolygon, rectangles_to_polygons
from shared.maps.grid import OCCUPIED, OccupancyGrid
from shared.messages import MapUpdate, Sightings

log = logging.getLogger(__name__)

_NS_PER_S = 1e9

Bounds = tuple[float, float, float, float]
"""(x0, y0, x1, y1) metres in the map frame."""


@dataclass(frozen=True)
class MapChange:
    """One `update` that changed the discovered cells: the new `version`; `blocked_m`, the bounds of the
    cells it newly blocked (None when it only cleared cells: a change that can block no route); and
    `cause_ns`, the stamp of the newest sighting whose evidence flipped a cell (0: decay alone)."""

    version: int
    blocked_m: Bounds | None
    cause_ns: int


class FusedMap:
    """The fleet's shared occupancy map over `base` (module docstring for the model).

    Not thread-safe: one owner calls `integrate` for every sighting and `update` once per tick.
    """

    def __init__(self, base: OccupancyGrid, config: FusionConfig | None = None) -> None:
        self.base = base
        self.config = config or FusionConfig()
        self.resolution_m = self.config.resolution_m or base.resolution_m
        self.origin_x_m = base.origin_x_m
        self.origin_y_m = base.origin_y_m
        self._base_values = resampled_base(base, self.resolution_m)
        self.height, self.width = self._base_values.shape
        self._frame = GridFrame(self.width, self.height, self.resolution_m, self.origin_x_m, self.origin_y_m)
        self._base_free = (self._base_values >= 0) & (self._base_values < OCCUPIED // 2)
        self._logodds = np.zeros((self.height, self.width), dtype=np.float32)
        self._discovered = np.zeros((self.height, self.width), dtype=bool)
        # Newest sighting stamp that touched each cell since the last update (-1: none).
        self._pending_stamp = np.full((self.height, self.width), -1, dtype=np.int64)
        # Version at which each cell's map value last changed (1: as on the base map).
        self._cell_version = np.ones((self.height, self.width), dtype=np.int64)
        self._tiles = TiledRectangles((self.height, self.width), tile_cells=self.config.tile_cells)
        self._tile_polys: dict[Tile, tuple[ConvexPolygon, ...]] = {}
        self._obstacles: tuple[ConvexPolygon, ...] = ()
        self._worlds: dict[tuple[int, float], PlanningWorld] = {}
        self._base_worlds: dict[float, PlanningWorld] = {}  # per radius: the base map without discoveries
        self._clock_ns: int | None = None  # time up to which decay has been applied
        self._last_cause_ns = 0  # the latest change's cause (kept in the saved state)
        self.version = 1
        """Grows by one on every `update` that changes the discovered cells."""
        self.last_update_ns = 0
        """now_ns of the latest `update` (the stamp of map updates)."""
        self.last_received_ns = 0
        """received_ns of the latest integrated sighting."""
        self.scans_integrated = 0
        self.scans_ignored = 0

    # ---- evidence --------------------------------------------------------------------------------
    def integrate(
        self,
        s: Sightings,
        *,
        received_ns: int,
        ignore_hits_near: Sequence[tuple[float, float, float]] = (),
    ) -> None:
        """Add one scan's evidence. Beams whose end point lies outside the map are ignored, and so is
        the whole scan when its origin does; the codec has already checked the values are finite.

        ignore_hits_near: discs (x_m, y_m, radius_m), e.g. the other robots at their latest poses: hits
        inside one give no hit evidence (robots are not map obstacles); their beams still free space.
        """
        if self._clock_ns is None:
            self._clock_ns = received_ns
        self.last_received_ns = received_ns
        if not origin_in_map(self._frame, s):
            self.scans_ignored += 1
            log.debug("sightings %s/%d: origin outside the map, ignored", s.robot_id, s.seq)
            return
        cells = scan_cells(
            self._frame, s, max_ray_length_m=self.config.max_ray_length_m, ignore_hits_near=ignore_hits_near
        )
        # the base map is the prior robots cannot argue with: its obstacles and unknown cells take no
        # evidence (a scan can neither clear a wall nor mark what the map does not know)
        base_free = self._base_free.reshape(-1)
        hit_flat, free_flat = cells.hits[base_free[cells.hits]], cells.frees[base_free[cells.frees]]
        cfg = self.config
        lo_flat = self._logodds.reshape(-1)
        lo_flat[free_flat] += cfg.miss_logodds
        lo_flat[hit_flat] += cfg.hit_logodds
        touched = np.concatenate([free_flat, hit_flat])
        lo_flat[touched] = np.clip(lo_flat[touched], cfg.min_logodds, cfg.max_logodds)
        stamp_flat = self._pending_stamp.reshape(-1)
        stamp_flat[touched] = np.maximum(stamp_flat[touched], s.stamp_ns)
        self.scans_integrated += 1

    # ---- versions --------------------------------------------------------------------------------
    def update(self, now_ns: int) -> MapChange | None:
        """Apply decay up to `now_ns` and recompute the discovered cells; if they changed, bump `version`
        and refresh the dirty tiles' rectangles, and return the change (None when nothing changed). A
        `now_ns` earlier than the previous one applies no decay."""
        if self._clock_ns is None:
            self._clock_ns = now_ns
        dt_s = max(0, now_ns - self._clock_ns) / _NS_PER_S
        self._clock_ns = max(self._clock_ns, now_ns)
        self.last_update_ns = now_ns
        rate = self.config.decay_logodds_per_s
        if dt_s > 0 and rate > 0:
            step = np.float32(rate * dt_s)
            lo = self._logodds
            np.copyto(lo, np.sign(lo) * np.maximum(np.abs(lo) - step, 0.0).astype(np.float32))
        lo, cfg = self._logodds, self.config
        kept = self._discovered & (lo >= cfg.release_logodds)  # hysteresis: it stays till L falls below
        discovered = ((lo >= cfg.occupied_logodds) | kept) & self._base_free
        flipped = discovered != self._discovered
        change = self._apply(discovered, flipped) if flipped.any() else None
        self._pending_stamp.fill(-1)
        return change

    def _apply(self, discovered: npt.NDArray[np.bool_], flipped: npt.NDArray[np.bool_]) -> MapChange:
        """Make `discovered` (which differs from the current cells where `flipped`) the next version."""
        causes = self._pending_stamp[flipped]
        self._last_cause_ns = int(causes.max()) if (causes >= 0).any() else 0
        self._discovered = discovered
        self.version += 1
        self._cell_version[flipped] = self.version
        rows, cols = np.nonzero(flipped & discovered)
        blocked: Bounds | None = None
        if len(rows):
            res = self.resolution_m
            blocked = (
                self.origin_x_m + float(cols.min()) * res,
                self.origin_y_m + float(rows.min()) * res,
                self.origin_x_m + float(cols.max() + 1) * res,
                self.origin_y_m + float(rows.max() + 1) * res,
            )
        self._refresh_tiles(flipped)
        self._worlds = {k: w for k, w in self._worlds.items() if k[0] == self.version}
        log.debug(
            "map version %d: %d cells flipped, %d discovered",
            self.version,
            int(flipped.sum()),
            int(discovered.sum()),
        )
        return MapChange(self.version, blocked, self._last_cause_ns)

    def _refresh_tiles(self, flipped: npt.NDArray[np.bool_]) -> None:
        """Recompute the rectangles of the tiles holding a `flipped` (H, W) cell, and the obstacle list."""
        for tile in self._tiles.update(self._discovered, flipped):
            rects = self._tiles.tile_rects(tile)
            if rects:
                self._tile_polys[tile] = tuple(
                    rectangles_to_polygons(rects, self.resolution_m, self.origin_x_m, self.origin_y_m)
                )
            else:
                self._tile_polys.pop(tile, None)
        self._obstacles = tuple(p for t in sorted(self._tile_polys) for p in self._tile_polys[t])

    # ---- views -----------------------------------------------------------------------------------
    @property
    def tiles(self) -> TiledRectangles:
        """The per-tile rectangle cover of the discovered cells (read it, do not modify it)."""
        return self._tiles

    def discovered_mask(self) -> npt.NDArray[np.bool_]:
        """(H, W) bool copy: the discovered obstacle cells of the current version."""
        return self._discovered.copy()

    def discovered_obstacles(self) -> tuple[ConvexPolygon, ...]:
        """The discovered cells of the current version as disjoint axis-aligned rectangles (metres)."""
        return self._obstacles

    def planning_world(self, robot_radius_m: float) -> PlanningWorld:
        """The base grid plus the discovered obstacles for a robot of `robot_radius_m`, built once per
        (version, radius)."""
        key = (self.version, float(robot_radius_m))
        world = self._worlds.get(key)
        if world is None:
            # the base map's own world per radius, built once: each version's world shares its tables
            plain = self._base_worlds.get(float(robot_radius_m))
            if plain is None:
                plain = self._base_worlds[float(robot_radius_m)] = PlanningWorld(
                    self.base, robot_radius_m=robot_radius_m
                )
            world = plain.with_obstacles(self._obstacles) if self._obstacles else plain
            self._worlds[key] = world
        return world

    def occupancy(self) -> npt.NDArray[np.int8]:
        """(H, W) int8 map values: the base map's, with discovered cells 100."""
        out = self._base_values.copy()
        out[self._discovered] = OCCUPIED
        return out

    def probability_grid(self) -> npt.NDArray[np.float64]:
        """(H, W) float64 occupancy probability of the evidence alone, 1 / (1 + e^-L); 0.5 unseen."""
        return np.asarray(1.0 / (1.0 + np.exp(-self._logodds.astype(np.float64))))

    def logodds(self) -> npt.NDArray[np.float32]:
        """(H, W) float32 copy of the evidence log-odds."""
        return self._logodds.copy()

    def to_map_update(self, *, full: bool, base_version: int | None = None) -> MapUpdate:
        """The current version as a `MapUpdate`, stamped with the latest `update` time.

        full: every cell in `grid` (base_version 0). Otherwise a delta of the cells whose value changed
        after `base_version` (None: the previous version, or 1), which must lie in [1, version].
        """
        values = self.occupancy()
        if full:
            return self._map_update(full=True, base_version=0, grid=values.tobytes())
        base = max(1, self.version - 1) if base_version is None else base_version
        if not 1 <= base <= self.version:
            raise ValueError(f"base_version must be within [1, {self.version}], got {base}")
        cells = np.flatnonzero(self._cell_version.reshape(-1) > base)
        return self._map_update(
            full=False,
            base_version=base,
            cells=cells.tolist(),
            values=values.reshape(-1)[cells].astype(int).tolist(),
        )

    def _map_update(
        self,
        *,
        full: bool,
        base_version: int,
        grid: bytes = b"",
        cells: list[int] | None = None,
        values: list[int] | None = None,
    ) -> MapUpdate:
        return MapUpdate(
            map_version=self.version,
            stamp_ns=self.last_update_ns,
            origin_x_m=self.origin_x_m,
            origin_y_m=self.origin_y_m,
            resolution_m=self.resolution_m,
            width=self.width,
            height=self.height,
            full=full,
            base_version=base_version,
            grid=grid,
            cells=cells or [],
            values=values or [],
        )

    # ---- durable state and following another edge ------------------------------------------------
    def export_state(self) -> FusionState:
        """The evidence, version and discovered cells as a `FusionState` (copies; pending sighting
        stamps are not kept: a resumed map's next change has cause 0 unless new sightings arrive)."""
        changed = np.flatnonzero(self._cell_version.reshape(-1) != 1)
        return FusionState(
            width=self.width,
            height=self.height,
            resolution_m=self.resolution_m,
            origin_x_m=self.origin_x_m,
            origin_y_m=self.origin_y_m,
            version=self.version,
            logodds=self._logodds.astype("<f4").tobytes(),
            discovered=np.packbits(self._discovered.reshape(-1)).tobytes(),
            changed_cells=changed.tolist(),
            changed_versions=self._cell_version.reshape(-1)[changed].tolist(),
            clock_ns=self._clock_ns,
            last_update_ns=self.last_update_ns,
            last_change_cause_ns=self._last_cause_ns,
            last_received_ns=self.last_received_ns,
        )

    def restore_state(self, state: FusionState) -> None:
        """Resume from `state` (same version, evidence and discovered obstacles). Raises ValueError,
        leaving this map unchanged, when `state` is for another grid or is inconsistent."""
        grids = unpack_state(state, self._frame)
        cfg = self.config
        self._logodds = np.clip(grids.logodds, cfg.min_logodds, cfg.max_logodds).astype(np.float32)
        self._discovered = grids.discovered & self._base_free
        self._cell_version = np.ones((self.height, self.width), dtype=np.int64)
        self._cell_version.reshape(-1)[grids.cells] = grids.versions
        self._pending_stamp.fill(-1)
        self._tiles = TiledRectangles((self.height, self.width), tile_cells=cfg.tile_cells)
        self._tile_polys = {}
        self._refresh_tiles(np.ones_like(self._discovered))
        self._worlds = {}
        self.version = state.version
        self._clock_ns = state.clock_ns
        self.last_update_ns = state.last_update_ns
        self._last_cause_ns = state.last_change_cause_ns
        self.last_received_ns = state.last_received_ns

    def follow(self, update: MapUpdate) -> bool:
        """Adopt another edge's full map update (a standby following the primary): its version and its
        discovered cells. Returns whether the discovered cells or the version changed; raises ValueError
        for a delta or an update of another grid.

        Only the thresholded grid travels, so what is kept is approximate: a cell the other edge found
        occupied and this map did not gets `max_logodds` (it may outlive the other edge's copy by up to
        `seconds_to_clear()`), one it found free loses this map's hit evidence (set to 0), and the other
        cells keep this map's own evidence (from the sightings it fused itself).
        """
        if not update.full:
            raise ValueError("follow() takes full map updates only")
        if (update.width, update.height) != (self.width, self.height) or len(update.grid) != (
            self.width * self.height
        ):
            raise ValueError(
                f"map update is {update.width}x{update.height} ({len(update.grid)} bytes), this map is "
                f"{self.width}x{self.height}"
            )
        grid = np.frombuffer(update.grid, dtype=np.int8).reshape(self.height, self.width)
        discovered = (grid >= OCCUPIED) & self._base_free
        cfg = self.config
        lo = self._logodds
        lo[discovered & (lo < cfg.occupied_logodds)] = cfg.max_logodds
        lo[~discovered & (lo >= cfg.occupied_logodds)] = 0.0
        flipped = discovered != self._discovered
        changed = bool(flipped.any()) or update.map_version != self.version
        if not changed:
            return False
        self.version = max(1, update.map_version)
        self._discovered = discovered
        self._cell_version[flipped] = self.version
        np.minimum(self._cell_version, self.version, out=self._cell_version)
        self._refresh_tiles(flipped)
        self._worlds = {}  # a version number may come back with other cells: drop every cached world
        self.last_update_ns = max(self.last_update_ns, update.stamp_ns)
        return True


__all__ = ["FusedMap", "MapChange"]
