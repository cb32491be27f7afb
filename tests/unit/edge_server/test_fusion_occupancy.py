"""The fused occupancy map: evidence, decay, versions, discovered obstacles (edge_server.fusion)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge_server.fusion import FusedMap, FusionConfig, MapChange, TiledRectangles
from shared import codec
from shared.geometry import ConvexPolygon
from shared.maps.grid import OccupancyGrid
from shared.messages import MapUpdate, Sightings
from tests.support.scans import simulated_scan

RES_M = 0.25
S_NS = 1_000_000_000


def _grid(size_cells: int = 40, *, wall: bool = False) -> OccupancyGrid:
    occ = np.zeros((size_cells, size_cells), dtype=np.int8)
    if wall:
        occ[:, 30] = 100  # a base-map wall at x in [7.5, 7.75]
    return OccupancyGrid(occ, resolution_m=RES_M)


def _box_cells(fm: FusedMap) -> np.ndarray:
    mask = np.zeros((fm.height, fm.width), dtype=bool)
    mask[20:24, 20:24] = True
    return mask


def _paint(fm: FusedMap) -> np.ndarray:
    """The discovered obstacles painted back onto the grid (cell centres inside a rectangle)."""
    cols, rows = np.meshgrid(np.arange(fm.width), np.arange(fm.height))
    centres = np.stack([cols, rows], -1).reshape(-1, 2) * fm.resolution_m + fm.resolution_m / 2
    count = np.zeros(len(centres), dtype=int)
    for p in fm.discovered_obstacles():
        count += p.contains(centres)
    assert count.max(initial=0) <= 1, "discovered rectangles overlap"
    return np.asarray((count == 1).reshape(fm.height, fm.width))


def _discover(
    fm: FusedMap, origin: tuple[float, float] = (3.0, 5.5), t0_ns: int = 0
) -> tuple[int, MapChange]:
    """Scan until the box is discovered; returns the number of scans it took and the change."""
    for k in range(1, 10):
        fm.integrate(simulated_scan(origin, stamp_ns=t0_ns + k, seq=k), received_ns=t0_ns + k)
        if change := fm.update(t0_ns + k):
            return k, change
    raise AssertionError("never discovered")


def test_hidden_box_is_discovered_in_two_or_three_scans() -> None:
    fm = FusedMap(_grid())
    assert fm.version == 1 and fm.discovered_obstacles() == ()
    scans, change = _discover(fm)
    assert 2 <= scans <= 3
    assert fm.version == change.version == 2
    found = fm.discovered_mask()
    assert found.any()
    assert not (found & ~_box_cells(fm)).any(), "only cells of the box are discovered"
    assert found[20:24, 20].all(), "the face the robot sees (x = 5.0) is discovered"
    np.testing.assert_array_equal(_paint(fm), found)
    assert change.cause_ns == scans  # the stamp of the scan that flipped the cells
    # the bounds of what the change blocked: the discovered cells, and within the box
    x0, y0, x1, y1 = change.blocked_m or (math.nan,) * 4
    rows, cols = np.nonzero(found)
    assert (x0, y0) == (cols.min() * RES_M, rows.min() * RES_M)
    assert (x1, y1) == ((cols.max() + 1) * RES_M, (rows.max() + 1) * RES_M)
    assert 5.0 <= x0 < x1 <= 6.0 and 5.0 <= y0 < y1 <= 6.0


def test_removed_obstacle_is_cleared_by_free_rays() -> None:
    fm = FusedMap(_grid())
    _discover(fm)
    for k in range(5):  # keep seeing it: it stays and saturates
        fm.integrate(simulated_scan((3.0, 5.5), stamp_ns=10 + k), received_ns=10 + k)
        fm.update(10 + k)
    version = fm.version
    for k in range(1, 12):  # the box is gone: beams pass through where it was
        fm.integrate(simulated_scan((3.0, 5.5), obstacles=(), stamp_ns=100 + k), received_ns=100 + k)
        if change := fm.update(100 + k):
            break
    assert k <= 7 and change is not None
    assert not fm.discovered_mask().any()
    assert fm.discovered_obstacles() == ()
    assert fm.version == version + 1
    assert change.cause_ns == 100 + k
    assert change.blocked_m is None  # a change that only cleared cells blocks nothing


def test_unconfirmed_evidence_decays_and_clears_after_the_configured_time() -> None:
    cfg = FusionConfig(decay_logodds_per_s=0.5)
    fm = FusedMap(_grid(), cfg)
    for k in range(6):  # saturate without any elapsed time
        fm.integrate(simulated_scan((3.0, 5.5), stamp_ns=k), received_ns=0)
    assert fm.update(0)
    clear_s = cfg.seconds_to_clear()
    assert clear_s == pytest.approx((3.5 - 0.75) / 0.5)  # from saturation down to the release level
    assert not fm.update(int((clear_s - 0.1) * S_NS))
    assert fm.discovered_mask().any()
    change = fm.update(int((clear_s + 0.1) * S_NS))
    assert change is not None and not fm.discovered_mask().any()
    assert change.cause_ns == 0  # decay, not a sighting, made this change
    fm.update(100 * S_NS)
    assert np.all(fm.logodds() == 0)  # all evidence, free space too, decays to "unknown"


def test_a_cell_near_the_threshold_does_not_flip_with_every_sighting() -> None:
    cfg = FusionConfig(decay_logodds_per_s=0.2)
    fm = FusedMap(_grid(), cfg)
    versions = []
    for k in range(60):  # a hit every 3 s: L climbs over 1.5, decays 0.6, climbs back...
        if k % 3 == 0:
            fm.integrate(simulated_scan((3.0, 5.5), stamp_ns=k * S_NS), received_ns=k * S_NS)
        fm.update(k * S_NS)
        versions.append(fm.version)
    assert fm.discovered_mask()[20:24, 20].all()
    # the cells were discovered once and stayed: one version for the crate, not one per hit and decay
    assert versions[-1] - versions[5] <= 1
    no_release = FusedMap(_grid(), FusionConfig(decay_logodds_per_s=0.2, release_logodds=1.5))
    flips = 0
    for k in range(60):
        if k % 3 == 0:
            no_release.integrate(simulated_scan((3.0, 5.5), stamp_ns=k * S_NS), received_ns=k * S_NS)
        flips += no_release.update(k * S_NS) is not None
    assert flips >= 3  # without hysteresis the same hits make a version each time L crosses 1.5


def test_confirmed_evidence_survives_decay() -> None:
    fm = FusedMap(_grid(), FusionConfig(decay_logodds_per_s=0.5))
    for k in range(40):  # one scan per second for 40 s: far beyond the clearing time
        fm.integrate(simulated_scan((3.0, 5.5), stamp_ns=k * S_NS), received_ns=k * S_NS)
        fm.update(k * S_NS)
    assert fm.discovered_mask()[20:24, 20].all()


def test_base_obstacles_never_clear_and_are_never_discovered() -> None:
    fm = FusedMap(_grid(wall=True))
    base = fm.occupancy()
    wall = base == 100
    assert wall[:, 30].all()
    # Free rays straight through the wall, many times: it stays on the map.
    for k in range(20):
        fm.integrate(simulated_scan((6.0, 5.0), obstacles=(), stamp_ns=k), received_ns=k)
        fm.update(k)
    assert fm.version == 1
    assert (fm.occupancy()[wall] == 100).all()
    assert (fm.logodds()[:, 30] == 0).all()  # the base map's obstacles take no evidence at all
    # Hits on the wall: the base map already has it, so nothing is discovered.
    wall_poly = ConvexPolygon.rectangle(7.5, 0.0, 7.75, 10.0)
    for k in range(5):
        fm.integrate(simulated_scan((6.0, 5.0), obstacles=(wall_poly,), stamp_ns=50 + k), received_ns=50 + k)
        assert not fm.update(50 + k)
    assert fm.version == 1 and not fm.discovered_mask().any()


def test_unknown_base_cells_take_no_evidence() -> None:
    occ = np.zeros((40, 40), dtype=np.int8)
    occ[:, 25:] = -1  # the map knows nothing east of x = 6.25
    fm = FusedMap(OccupancyGrid(occ, resolution_m=RES_M))
    far_box = ConvexPolygon.rectangle(7.0, 4.0, 7.5, 7.0)  # hits in the unknown part
    for k in range(10):
        fm.integrate(simulated_scan((5.0, 5.5), obstacles=(far_box,), stamp_ns=k), received_ns=k)
        fm.update(k)
    assert (fm.logodds()[:, 25:] == 0).all()
    assert (fm.occupancy()[:, 25:] == -1).all() and not fm.discovered_mask().any()
    assert (fm.logodds()[:, :25] < 0).any()  # the known free part did take the beams' free space


def test_version_bumps_only_on_change() -> None:
    fm = FusedMap(_grid())
    assert not fm.update(0)
    assert fm.version == 1
    fm.integrate(simulated_scan((3.0, 5.5), obstacles=()), received_ns=0)  # free evidence only
    assert not fm.update(1)
    assert fm.version == 1
    _discover(fm, t0_ns=10)
    assert fm.version == 2
    fm.integrate(simulated_scan((3.0, 5.5), stamp_ns=50), received_ns=50)  # the same obstacle again
    assert not fm.update(50)
    assert fm.version == 2


def test_points_and_origins_outside_the_map_are_ignored() -> None:
    fm = FusedMap(_grid())
    outside = Sightings(
        robot_id="r1", seq=1, stamp_ns=1, origin_x_m=5.0, origin_y_m=5.0, hits=[(100.0, 100.0), (-1.0, 5.0)]
    )
    fm.integrate(outside, received_ns=1)
    assert np.all(fm.logodds() == 0)
    origin_outside = Sightings(
        robot_id="r1", seq=2, stamp_ns=2, origin_x_m=-5.0, origin_y_m=5.0, hits=[(5.0, 5.0)]
    )
    fm.integrate(origin_outside, received_ns=2)
    assert np.all(fm.logodds() == 0)
    assert fm.scans_ignored == 1
    # One good point among bad ones still counts.
    mixed = Sightings(
        robot_id="r1", seq=3, stamp_ns=3, origin_x_m=5.0, origin_y_m=5.0, hits=[(1e9, 1e9), (6.1, 5.1)]
    )
    fm.integrate(mixed, received_ns=3)
    assert fm.logodds()[20, 24] > 0


def test_hit_beats_miss_within_a_scan_and_free_cells_exclude_the_hit() -> None:
    cfg = FusionConfig()
    fm = FusedMap(_grid(), cfg)
    # Beam one ends at (6.1, 5.1) (a hit), beam two passes through that cell towards (8.1, 5.1).
    s = Sightings(
        robot_id="r1",
        seq=1,
        stamp_ns=1,
        origin_x_m=4.1,
        origin_y_m=5.1,
        hits=[(6.1, 5.1)],
        free_ends=[(8.1, 5.1)],
    )
    fm.integrate(s, received_ns=1)
    lo = fm.logodds()
    assert lo[20, 24] == pytest.approx(cfg.hit_logodds)
    assert lo[20, 16:24] == pytest.approx(np.full(8, cfg.miss_logodds))
    assert lo[20, 25:33] == pytest.approx(np.full(8, cfg.miss_logodds))
    assert lo[20, 33] == 0
    assert lo[21].max() == 0 and lo[19].max() == 0


def test_hits_on_a_cell_border_land_in_the_obstacle_cell() -> None:
    fm = FusedMap(_grid())
    # From the right, the box face x = 6.0 is the left border of col 24: the hit belongs to col 23.
    s = Sightings(robot_id="r1", seq=1, stamp_ns=1, origin_x_m=8.0, origin_y_m=5.6, hits=[(6.0, 5.6)])
    fm.integrate(s, received_ns=1)
    lo = fm.logodds()
    assert lo[22, 23] > 0 and lo[22, 24] < 0


def test_hits_on_other_robots_are_ignored_but_their_beams_free_space() -> None:
    fm = FusedMap(_grid())
    s = Sightings(robot_id="r1", seq=1, stamp_ns=1, origin_x_m=1.1, origin_y_m=1.1, hits=[(3.1, 1.1)])
    fm.integrate(s, received_ns=1, ignore_hits_near=[(3.2, 1.1, 0.3), (9.0, 9.0, 0.3)])
    lo = fm.logodds()
    assert (lo > 0).sum() == 0 and lo[4, 4:13].max() < 0


def test_beams_are_cut_to_the_maximum_length() -> None:
    cfg = FusionConfig(max_ray_length_m=1.0)
    fm = FusedMap(_grid(), cfg)
    s = Sightings(robot_id="r1", seq=1, stamp_ns=1, origin_x_m=1.1, origin_y_m=1.1, hits=[(5.1, 1.1)])
    fm.integrate(s, received_ns=1)
    lo = fm.logodds()
    assert (lo > 0).sum() == 0, "a hit beyond the range gives no hit evidence"
    touched = np.nonzero(lo[4] < 0)[0]
    assert touched.min() == 4 and touched.max() == 8  # x from 1.1 to 2.1


def test_cause_is_the_newest_sighting_that_flipped_a_cell() -> None:
    fm = FusedMap(_grid())
    fm.integrate(simulated_scan((3.0, 5.5), stamp_ns=100), received_ns=500)
    fm.integrate(simulated_scan((3.0, 5.5), stamp_ns=300), received_ns=501)
    fm.integrate(simulated_scan((1.0, 1.0), obstacles=(), stamp_ns=900), received_ns=502)  # flips nothing
    change = fm.update(510)
    assert change is not None and change.cause_ns == 300
    assert fm.last_received_ns == 502


def test_map_updates_full_and_delta_round_trip_through_the_codec() -> None:
    fm = FusedMap(_grid(wall=True))
    first = fm.to_map_update(full=True, base_version=None)
    assert first.map_version == 1 and first.full
    grid_v1 = np.frombuffer(first.grid, dtype=np.int8).reshape(fm.height, fm.width).copy()
    _discover(fm)
    assert fm.version == 2
    delta = fm.to_map_update(full=False, base_version=1)
    decoded = codec.decode(codec.encode(delta), expected=MapUpdate)
    assert decoded == delta
    assert not decoded.full and decoded.base_version == 1 and decoded.map_version == 2
    assert set(decoded.values) == {100}
    applied = grid_v1.reshape(-1)
    applied[decoded.cells] = decoded.values
    full = codec.decode(codec.encode(fm.to_map_update(full=True, base_version=None)), expected=MapUpdate)
    np.testing.assert_array_equal(applied, np.frombuffer(full.grid, dtype=np.int8))
    assert full.stamp_ns == fm.last_update_ns
    assert fm.to_map_update(full=False, base_version=2).cells == []
    assert fm.to_map_update(full=False, base_version=None).base_version == 1
    with pytest.raises(ValueError):
        fm.to_map_update(full=False, base_version=3)
    with pytest.raises(ValueError):
        fm.to_map_update(full=False, base_version=0)


def test_planning_world_is_cached_per_version_and_radius() -> None:
    fm = FusedMap(_grid())
    w0 = fm.planning_world(0.25)
    assert fm.planning_world(0.25) is w0
    assert fm.planning_world(0.3) is not w0
    assert w0.extra_obstacles == ()
    _discover(fm)
    w1 = fm.planning_world(0.25)
    assert w1 is not w0
    assert w1.extra_obstacles == fm.discovered_obstacles()
    assert w1.grid is fm.base


def test_probability_grid() -> None:
    fm = FusedMap(_grid())
    p = fm.probability_grid()
    assert p.shape == (40, 40) and np.all(p == 0.5)
    _discover(fm)
    p = fm.probability_grid()
    assert p[20, 20] > 0.8 and p[20, 15] < 0.5 and p[0, 0] == 0.5


def test_coarser_fused_resolution_keeps_the_base_prior() -> None:
    occ = np.zeros((40, 40), dtype=np.int8)
    occ[0, 0] = 100
    occ[5, 7] = -1
    fm = FusedMap(OccupancyGrid(occ, resolution_m=RES_M), FusionConfig(resolution_m=0.5))
    assert (fm.height, fm.width) == (20, 20)
    base = fm.occupancy()
    assert base[0, 0] == 100 and base[2, 3] == -1 and (base == 0).sum() == 398
    _discover(fm)
    found = fm.discovered_mask()
    assert found[10:12, 10].all() and not found[:, :10].any()
    np.testing.assert_array_equal(_paint(fm), found)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0.2, 9.8), st.floats(0.2, 9.8), st.integers(0, 3), st.booleans()),
        min_size=1,
        max_size=10,
    )
)
def test_incremental_obstacles_match_a_from_scratch_decomposition(
    steps: list[tuple[float, float, int, bool]],
) -> None:
    boxes = [ConvexPolygon.rectangle(2.0 + 2 * i, 2.0, 2.6 + 2 * i, 7.0) for i in range(4)]
    fm = FusedMap(_grid(), FusionConfig(tile_cells=8))
    present = [True] * 4
    for k, (x, y, which, toggle) in enumerate(steps):
        if toggle:
            present[which] = not present[which]
        before = fm.discovered_mask()
        recomputed = fm.tiles.tiles_recomputed_total
        obstacles = tuple(b for b, on in zip(boxes, present, strict=True) if on)
        fm.integrate(simulated_scan((x, y), obstacles=obstacles, stamp_ns=k), received_ns=k)
        fm.update(k)
        now = fm.discovered_mask()
        flipped = now != before
        rows, cols = np.nonzero(flipped)
        dirty = {(int(r) // 8, int(c) // 8) for r, c in zip(rows, cols, strict=True)}
        assert fm.tiles.tiles_recomputed_total - recomputed == len(dirty)
        assert fm.tiles.rects() == TiledRectangles.from_mask(now, tile_cells=8).rects()
        np.testing.assert_array_equal(_paint(fm), now)


def test_config_is_validated() -> None:
    with pytest.raises(ValueError):
        FusionConfig(hit_logodds=0)
    with pytest.raises(ValueError):
        FusionConfig(miss_logodds=0.1)
    with pytest.raises(ValueError):
        FusionConfig(occupied_logodds=5.0, max_logodds=3.0)
    with pytest.raises(ValueError):
        FusionConfig(resolution_m=-1.0)
    with pytest.raises(ValueError):
        FusionConfig(max_ray_length_m=0.0)
    assert FusionConfig(decay_logodds_per_s=0).seconds_to_clear() == math.inf
