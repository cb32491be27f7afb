"""The edge's durable state (edge_server.persist): the file format and its checks, the atomic write, the
fused map's export/restore, and an edge on the in-memory bus that resumes from its file."""

from __future__ import annotations

import logging
import os
import struct
import zlib
from pathlib import Path
from typing import BinaryIO

import msgspec
import numpy as np
import pytest
from msgspec.structs import replace as msgspec_replace

from edge_server import persist
from edge_server.fusion import FusedMap
from edge_server.ledger import SightingMark
from edge_server.persist import (
    HEADER_BYTES,
    MAGIC,
    SCHEMA_VERSION,
    EdgeState,
    PlanState,
    StateFileError,
    TaskState,
    encode_state,
    load_state,
    save_state,
)
from edge_server.server import EdgeConfig, EdgeServer
from edge_server.tasks import TaskGenerator
from shared.codec import decode
from shared.geometry import ConvexPolygon
from shared.maps.grid import OccupancyGrid
from shared.maps.scenario import Station, load_scenario
from shared.messages import Goal, Route
from tests.support.memfleet import MemFleet as Fleet
from tests.support.paths import DATA
from tests.support.scans import simulated_scan

pytestmark = pytest.mark.timeout(120)

S_NS = 1_000_000_000


def _fused() -> FusedMap:
    """A 40x40 map of 0.25 m cells that has discovered the box at (5..6, 5..6) (version > 1)."""
    fused = FusedMap(OccupancyGrid(np.zeros((40, 40), dtype=np.int8), resolution_m=0.25))
    for k in range(3):
        fused.integrate(simulated_scan((3.0, 5.5), stamp_ns=k * S_NS), received_ns=k * S_NS)
        fused.update(k * S_NS)
    assert fused.version > 1 and fused.discovered_obstacles()
    return fused


def _state(fused: FusedMap | None = None) -> EdgeState:
    fused = fused or _fused()
    goal = Goal("r1", "r1-g2", 5, 4.0, 2.0)
    plans = [
        PlanState("r1", 0.25, goal=goal, waypoints=[(1.0, 1.0), (4.0, 2.0)], route_goal_id="r1-g2", seq=7),
        PlanState("r2", 0.3, goals_reached=3, pending="goal"),
    ]
    return EdgeState(
        edge_id="edge-1",
        fleet="demo",
        term=123,
        saved_ns=9,
        fusion=fused.export_state(),
        plans=plans,
        tasks=TaskState(goal_count={"r1": 2}),
        sightings={"r1": SightingMark(1, 40, 4_000, above=[43]), "r2": SightingMark(3, 9, 900, below=[1])},
    )


# ---- the file --------------------------------------------------------------------------------------
def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "edge.state"
    state = _state()
    save_state(path, state)
    assert load_state(path) == state
    data = path.read_bytes()
    assert data.startswith(MAGIC) and len(data) == HEADER_BYTES + struct.unpack_from("<Q", data, 12)[0]
    assert [p.name for p in tmp_path.iterdir()] == ["edge.state"]  # no temporary file left


def test_a_schema_1_file_loads_without_sightings_marks(tmp_path: Path) -> None:
    """tests/data/state-schema1.bin: `_state()` saved by the edge of c17e432, before the marks existed."""
    old = load_state(DATA / "state-schema1.bin")
    assert old == msgspec_replace(_state(), sightings={}, schema=1)
    payload = msgspec.msgpack.encode(msgspec_replace(old, schema=2))  # a payload that says another version
    head = struct.pack("<8sHHQI", MAGIC, 1, 0, len(payload), zlib.crc32(payload))
    _expect_error(tmp_path / "s", head + payload, "payload schema version 2, header 1")


def test_a_schema_2_file_loads_without_earlier_runs_records() -> None:
    """tests/data/state-schema2.bin: `_state()` saved by the edge of 9da4f61, before the marks held the
    records of the robots' earlier runs."""
    old = load_state(DATA / "state-schema2.bin")
    assert old == msgspec_replace(_state(), schema=2)
    assert all(m.earlier == [] for m in old.sightings.values())


def test_marks_carry_the_earlier_runs_records_through_the_state_file(tmp_path: Path) -> None:
    from edge_server.ledger import SightingLedger

    ledger = SightingLedger(clock=lambda: 0)
    for seq in range(1, 6):
        ledger.admit("r1", seq, 1_000 + seq, age_ns=0, run_ns=7_000)
    for seq in (1, 2, 4):  # an earlier run, met late (a history replay, stamped before the newest)
        ledger.admit("r1", seq, 500 + seq, age_ns=5_000_000_000, run_ns=600)
    marks = ledger.marks()
    assert [(e.run_ns, e.floor, e.contiguous_seq, e.above) for e in marks["r1"].earlier] == [(600, 1, 2, [4])]
    path = tmp_path / "edge.state"
    save_state(path, msgspec_replace(_state(), sightings=marks))
    again = SightingLedger(clock=lambda: 0)
    again.restore(load_state(path).sightings)
    assert not again.admit("r1", 2, 502, age_ns=5_000_000_000, run_ns=600)  # held in run 600's record
    assert again.admit("r1", 3, 503, age_ns=5_000_000_000, run_ns=600)
    assert not again.admit("r1", 5, 1_005, age_ns=0, run_ns=7_000)
    bad = msgspec_replace(marks["r1"], earlier=[msgspec_replace(marks["r1"].earlier[0], run_ns=99)])
    with pytest.raises(ValueError, match="r1"):
        again.check({"r1": bad})  # a record of a run the mark does not list


def _expect_error(path: Path, data: bytes, *words: str) -> None:
    path.write_bytes(data)
    with pytest.raises(StateFileError) as info:
        load_state(path)
    text = str(info.value)
    assert str(path) in text, text
    for word in words:
        assert word in text, text


@pytest.mark.parametrize("cut", [0, 5, HEADER_BYTES - 1, HEADER_BYTES, HEADER_BYTES + 10, -1])
def test_a_truncated_file_is_detected(tmp_path: Path, cut: int) -> None:
    data = encode_state(_state())
    _expect_error(tmp_path / "s", data[:cut], "truncated")


def test_a_flipped_byte_is_detected(tmp_path: Path) -> None:
    data = bytearray(encode_state(_state()))
    for i in (HEADER_BYTES, len(data) // 2, len(data) - 1):
        bad = bytearray(data)
        bad[i] ^= 0x01
        _expect_error(tmp_path / "s", bytes(bad), "checksum")


def test_wrong_magic_and_schema_version_are_detected(tmp_path: Path) -> None:
    data = encode_state(_state())
    _expect_error(tmp_path / "s", b"NOTSTATE" + data[8:], "not an edgefleet state file")
    payload = data[HEADER_BYTES:]
    newer = struct.pack("<8sHHQI", MAGIC, SCHEMA_VERSION + 1, 0, len(payload), zlib.crc32(payload))
    _expect_error(tmp_path / "s", newer + payload, f"schema version {SCHEMA_VERSION + 1}")
    _expect_error(tmp_path / "s", data + b"\x00", "1 bytes after")


def test_a_valid_checksum_over_a_foreign_payload_is_detected(tmp_path: Path) -> None:
    payload = b"\x93\x01\x02\x03"  # msgpack, but not an EdgeState
    head = struct.pack("<8sHHQI", MAGIC, SCHEMA_VERSION, 0, len(payload), zlib.crc32(payload))
    _expect_error(tmp_path / "s", head + payload, "does not decode")


def test_a_write_failing_midway_leaves_the_old_file_intact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "edge.state"
    old = _state()
    save_state(path, old)
    newer = EdgeState("edge-1", "demo", 999, 10, old.fusion)

    def half_then_fail(f: BinaryIO, data: bytes) -> None:
        f.write(data[: len(data) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(persist, "_write_all", half_then_fail)
    with pytest.raises(OSError, match="No space"):
        save_state(path, newer)
    monkeypatch.undo()

    def fsync_fails(fd: int) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", fsync_fails)
    with pytest.raises(OSError, match="Input/output"):
        save_state(path, newer)
    monkeypatch.undo()
    assert load_state(path) == old
    assert [p.name for p in tmp_path.iterdir()] == ["edge.state"]  # the temporary files are gone
    save_state(path, newer)
    assert load_state(path).term == 999


# ---- the fused map ---------------------------------------------------------------------------------
def test_fused_map_export_restore_resumes_version_evidence_and_obstacles() -> None:
    fused = _fused()
    fresh = FusedMap(fused.base)
    fresh.restore_state(fused.export_state())
    assert fresh.version == fused.version
    np.testing.assert_array_equal(fresh.logodds(), fused.logodds())
    np.testing.assert_array_equal(fresh.discovered_mask(), fused.discovered_mask())
    assert fresh.discovered_obstacles() == fused.discovered_obstacles()
    assert fresh.to_map_update(full=False, base_version=1) == fused.to_map_update(full=False, base_version=1)
    # both evolve alike: the same decay and sightings give the same versions
    for m in (fused, fresh):
        m.integrate(
            simulated_scan((3.0, 5.5), obstacles=(ConvexPolygon.rectangle(5, 3, 6, 4),)), received_ns=4 * S_NS
        )
        m.update(60 * S_NS)
    assert fresh.version == fused.version
    np.testing.assert_array_equal(fresh.discovered_mask(), fused.discovered_mask())


def test_fused_map_restore_rejects_another_grid_and_changes_nothing() -> None:
    state = _fused().export_state()
    other = FusedMap(OccupancyGrid(np.zeros((30, 40), dtype=np.int8), resolution_m=0.25))
    with pytest.raises(ValueError, match="40x40"):
        other.restore_state(state)
    assert other.version == 1 and not other.discovered_mask().any()


def test_task_generator_position_round_trips() -> None:
    stations = [Station("shelf_a", (1.0, 1.0)), Station("shelf_b", (5.0, 1.0)), Station("dock_1", (3.0, 4.0))]
    gen = TaskGenerator(stations, seed=3)
    for _ in range(3):
        gen.next_goal("r1", 0)
    gen.next_goal("r2", 0)
    copy = TaskGenerator(stations, seed=3)
    copy.restore_state(gen.export_state())
    assert [copy.next_goal("r1", 0) for _ in range(4)] == [gen.next_goal("r1", 0) for _ in range(4)]
    assert copy.target("r2") == gen.target("r2")


# ---- an edge that resumes --------------------------------------------------------------------------
def _routes(fleet: Fleet) -> list[Route]:
    return [decode(r.payload, expected=Route) for r in fleet.routes.drain()]


def test_an_edge_resumes_its_map_goals_and_routes_with_a_higher_term(tmp_path: Path) -> None:
    path = tmp_path / "edge.state"
    scenario = load_scenario(DATA / "crossing.toml")
    fleet = Fleet(scenario, tasks=False, state_path=path)
    try:
        fleet.step(8.0)  # a sees the crate; b drives its route
        old = fleet.edge
        assert old.fusion.version > 1 and old.fusion.discovered_obstacles()
        assert old.plans["b"].waypoints is not None
        version, mask = old.fusion.version, old.fusion.discovered_mask()
        obstacles = old.fusion.discovered_obstacles()
        goals = {rid: p.goal for rid, p in old.plans.items()}
        old_term = old.term
        old.stop()
        marks = old.sightings.marks()
        assert marks["a"].contiguous_seq == fleet.agents["a"].evidence.seq >= 1
        assert path.exists()

        new = EdgeServer(fleet.bus.transport(), scenario, old.cfg, clock_ns=lambda: fleet.now)
        fleet.replace_edge(new)
        assert new.fusion.version == version
        np.testing.assert_array_equal(new.fusion.discovered_mask(), mask)
        assert new.fusion.discovered_obstacles() == obstacles
        assert {rid: p.goal for rid, p in new.plans.items()} == goals
        assert new.term > old_term  # the fake clock stands still: saved term + 1
        assert new.sightings.marks() == marks  # the sightings the resumed map holds
        _routes(fleet)
        fleet.step(0.5)
        sent = [r for r in _routes(fleet) if r.robot_id == "b"]
        assert sent and all(r.term == new.term for r in sent)
        goal_b = goals["b"]
        assert goal_b is not None and sent[0].goal_id == goal_b.goal_id  # the saved route, not a new plan
        assert fleet.agents["b"].routes.last_order == (new.term, sent[-1].seq)  # b accepted it
    finally:
        fleet.close()


def test_a_corrupt_state_file_is_set_aside_and_the_edge_starts_fresh(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "edge.state"
    data = bytearray(encode_state(_state()))
    data[-3] ^= 0xFF
    path.write_bytes(bytes(data))
    scenario = load_scenario(DATA / "crossing.toml")
    fleet = Fleet(scenario, tasks=False)
    try:
        with caplog.at_level(logging.ERROR, logger="edge_server.durable"):
            edge = EdgeServer(fleet.bus.transport(), scenario, EdgeConfig(state_path=path))
            edge.configure()
        assert any(
            "checksum" in r.getMessage() and "starting fresh" in r.getMessage() for r in caplog.records
        )
        assert edge.fusion.version == 1 and not edge.plans
        aside = [p.name for p in tmp_path.iterdir() if p.name.startswith("edge.state.corrupt-")]
        assert len(aside) == 1 and not path.exists()
        assert (tmp_path / aside[0]).read_bytes() == bytes(data)  # kept as it was, for inspection
        edge.stop()
        assert load_state(path).fleet == "demo"  # the fresh edge saved its own state on stop
    finally:
        fleet.close()


def test_a_state_for_another_map_is_set_aside(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "edge.state"
    save_state(path, _state())  # a 40x40 map, not crossing's
    scenario = load_scenario(DATA / "crossing.toml")
    fleet = Fleet(scenario, tasks=False)
    try:
        with caplog.at_level(logging.ERROR, logger="edge_server.durable"):
            edge = EdgeServer(fleet.bus.transport(), scenario, EdgeConfig(state_path=path))
            edge.configure()
        assert any("40x40" in r.getMessage() for r in caplog.records)
        assert edge.fusion.version == 1 and not edge.plans
        edge.stop()
    finally:
        fleet.close()


def test_a_state_with_inconsistent_sightings_marks_is_set_aside(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    scenario = load_scenario(DATA / "crossing.toml")
    fleet = Fleet(scenario, tasks=False)
    path = tmp_path / "edge.state"
    try:
        edge = EdgeServer(fleet.bus.transport(), scenario, EdgeConfig(state_path=path))
        good = edge.export_state(0)
        edge.stop()
        bad = msgspec_replace(good, sightings={"a": SightingMark(5, 3, 1)})  # floor above its run
        save_state(path, bad)
        with caplog.at_level(logging.ERROR, logger="edge_server.durable"):
            edge = EdgeServer(fleet.bus.transport(), scenario, EdgeConfig(state_path=path))
            edge.configure()
        assert any("sightings mark of robot 'a'" in r.getMessage() for r in caplog.records)
        assert edge.sightings.marks() == {} and not path.exists()
        edge.stop()
    finally:
        fleet.close()
