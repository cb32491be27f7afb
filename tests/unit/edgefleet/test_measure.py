"""`edgefleet measure`: the report's aggregation and the observer's recording on synthetic input, and one
short real sweep (router, edge, robots behind link emulators) whose report holds every required field."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from edgefleet.measure_report import (
    PLOTS,
    REQUIRED_FIELDS,
    RunRecording,
    aggregate_run,
    compare,
    format_markdown,
    write_report,
)
from shared.codec import encode
from shared.keys import Keys
from shared.messages import Pose, Route, Status

KEYS = Keys("measure")
MS = 1_000_000


def synthetic_raw(mode: str, delay_ms: float, *, up: int, dev: list[float]) -> dict[str, Any]:
    """A raw run of two robots, one emulator each, over a 10 s window."""
    return {
        "mode": mode,
        "delay_ms": delay_ms,
        "jitter_ms": 0.0,
        "bandwidth_kbps": None,
        "robots": ["r1", "r2"],
        "robots_per_process": 1,
        "window_s": 10.0,
        "ready": True,
        "wire": [
            {"robots": ["r1"], "bytes_up": up, "bytes_down": 2000},
            {"robots": ["r2"], "bytes_up": 3 * up, "bytes_down": 6000},
        ],
        "topics": {
            "r1": {"pose": {"messages": 200, "bytes": 30_000}, "route": {"messages": 10, "bytes": 5000}},
            "r2": {"pose": {"messages": 200, "bytes": 30_000}},
        },
        "samples": {
            "pose_latency_s": {"r1": [0.001 * (i + 1) for i in range(100)], "r2": []},
            "route_age_s": {"r1": [0.002, 0.004], "r2": [0.003]},
            "lateral_dev_m": {"r1": dev, "r2": [0.0]},
            "route_dev_m": {"r1": [*dev, 0.5], "r2": [0.0]},
        },
        "modes": {"r1": {"tracking": 3, "recovering": 1}, "r2": {"tracking": 1}},
        "edge_metrics": {
            "pose_age_s": {"count": 400, "p50": 0.003, "p90": 0.005, "p99": 0.009, "max": 0.02},
            "robots": {"r1": {"pose_age_s": {"p99": 0.008}}},
            "sighting_to_route_s": {"robot": {"count": 3, "p50": 0.05, "p99": 0.08}, "edge": {"p99": 0.07}},
            "plan_time_s": {"count": 4, "p50": 0.2, "p99": 0.4},
            "clock": {"r1": {"offset_ns": -120_000, "rtt_ns": 400_000}},
            "rejected_total": 0,
        },
        "monitor": {
            "collisions_obstacle": 1,
            "collisions_robot": 2,
            "goals_reached": 3,
            "distance_m": 12.5,
            "max_lateral_dev_m": max(dev, default=0.0),
        },
        "exit_codes": {"router": 0},
        "cpu_s": {"router": 0.5, "edge": 3.0, "robot-r1": 2.0, "robot-r2": 4.0, "observer": 1.0},
        "load_avg_1min": 1.25,
        "robot_loops": {
            "robot-r1": {"overruns": 2, "rounds": 100, "tick_cpu_ms": 1.0},
            "robot-r2": {"overruns": 3, "rounds": 300, "tick_cpu_ms": 2.0},
        },
    }


def test_aggregate_run_rates_latencies_and_deviation() -> None:
    entry = aggregate_run(synthetic_raw("edge", 50, up=1000, dev=[0.03, 0.04]))
    assert entry["name"] == "edge-50ms"
    # (1000 + 3000) B over 10 s and 2 robots
    assert entry["uplink_wire_bytes_per_robot_s"] == pytest.approx(200.0)
    assert entry["downlink_wire_bytes_per_robot_s"] == pytest.approx(400.0)
    assert entry["per_robot"]["r2"]["uplink_wire_bytes_per_s"] == pytest.approx(300.0)
    assert entry["uplink_payload_bytes_per_robot_s"] == pytest.approx(3000.0)
    assert entry["downlink_payload_bytes_per_robot_s"] == pytest.approx(250.0)
    assert entry["topics"]["pose"]["messages_per_robot_s"] == pytest.approx(20.0)
    assert entry["pose_latency_p99_s"] == 0.009  # the edge's offset-corrected pose age
    assert entry["pose_latency_monitor_p50_s"] == pytest.approx(0.0505)
    assert entry["per_robot"]["r2"]["pose_latency_p50_s"] is None
    assert entry["route_latency_p50_s"] == pytest.approx(0.003)
    assert entry["sighting_to_route_p99_s"] == 0.08 and entry["sighting_to_route_count"] == 3
    assert entry["plan_time_p50_s"] == 0.2
    assert entry["max_lateral_dev_m"] == pytest.approx(0.04)
    assert entry["rms_lateral_dev_m"] == pytest.approx(math.sqrt((0.03**2 + 0.04**2) / 3))
    assert entry["max_route_dev_m"] == 0.5
    assert entry["tracking_fraction"] == pytest.approx(0.8)
    assert entry["mode_fractions"] == {"recovering": pytest.approx(0.2), "tracking": pytest.approx(0.8)}
    assert entry["collisions"] == 3 and entry["goals_reached"] == 3
    assert entry["clock_offset_max_abs_ns"] == 120_000
    assert entry["per_robot"]["r1"]["clock_rtt_ns"] == 400_000
    assert set(REQUIRED_FIELDS) <= set(entry)


def test_aggregate_run_reports_the_runs_load() -> None:
    entry = aggregate_run(synthetic_raw("edge", 0, up=1000, dev=[0.01]))
    # CPU seconds over the 10 s window, the robot processes summed under one role
    assert entry["cpu_cores"] == {
        "edge": pytest.approx(0.3),
        "observer": pytest.approx(0.1),
        "robots": pytest.approx(0.6),
        "router": pytest.approx(0.05),
    }
    assert entry["load_avg_1min"] == 1.25
    assert entry["robot_loop_overruns"] == 5 and entry["robot_loop_rounds"] == 400
    assert entry["robot_tick_cpu_ms"] == pytest.approx((100 * 1.0 + 300 * 2.0) / 400)  # per round
    md = format_markdown(
        {"command": "c", "settings": _settings(), "runs": [entry], "compare": compare([entry])}
    )
    assert "| mode | delay ms | edge cores | observer cores | robots cores | router cores |" in md
    assert "| edge | 0 | 0.30 | 0.10 | 0.60 | 0.05 | 1.25 | 1.750 | 5 of 400 |" in md


def test_a_run_without_load_readings_reports_none() -> None:
    raw = synthetic_raw("edge", 0, up=1000, dev=[0.01])
    for key in ("cpu_s", "load_avg_1min", "robot_loops"):
        del raw[key]
    entry = aggregate_run(raw)
    assert entry["cpu_cores"] == {} and entry["load_avg_1min"] is None
    assert entry["robot_loop_overruns"] is None and entry["robot_tick_cpu_ms"] is None
    raw["robot_loops"] = {
        "robot-r1": {"overruns": 4, "rounds": None, "tick_cpu_ms": None}
    }  # killed: no summary
    entry = aggregate_run(raw)
    assert entry["robot_loop_overruns"] == 4 and entry["robot_tick_cpu_ms"] is None


def test_central_mode_sightings_do_not_count_as_uplink_payload() -> None:
    raw = synthetic_raw("central", 0, up=1000, dev=[0.01])
    raw["topics"]["r1"]["sightings"] = {"messages": 10, "bytes": 10_000}
    assert aggregate_run(raw)["uplink_payload_bytes_per_robot_s"] == pytest.approx(3000.0)
    raw["mode"] = "edge"
    assert aggregate_run(raw)["uplink_payload_bytes_per_robot_s"] == pytest.approx(3500.0)


def test_aggregate_run_without_measurements_gives_none_not_nan() -> None:
    raw = synthetic_raw("central", 0, up=0, dev=[])
    raw["samples"] = {}
    raw["edge_metrics"] = {}
    raw["monitor"] = {}
    entry = aggregate_run(raw)
    for key in ("max_lateral_dev_m", "rms_lateral_dev_m", "pose_latency_p99_s", "sighting_to_route_p99_s"):
        assert entry[key] is None
    assert entry["collisions"] == 0
    json.dumps(entry, allow_nan=False)


def test_compare_ratio_and_deviation_relative_to_no_delay() -> None:
    runs = [
        aggregate_run(synthetic_raw("edge", 0, up=100, dev=[0.02])),
        aggregate_run(synthetic_raw("edge", 200, up=100, dev=[0.021])),
        aggregate_run(synthetic_raw("central", 0, up=2000, dev=[0.02])),
        aggregate_run(synthetic_raw("central", 200, up=2000, dev=[0.08])),
    ]
    cmp = compare(runs)
    assert cmp["uplink_wire_ratio_edge_over_central"] == {
        "0": pytest.approx(0.05),
        "200": pytest.approx(0.05),
    }
    assert cmp["deviation_vs_delay"]["edge"]["200"]["max_relative"] == pytest.approx(1.05)
    assert cmp["deviation_vs_delay"]["central"]["200"]["max_relative"] == pytest.approx(4.0)
    text = format_markdown(
        {"command": "edgefleet measure x", "settings": _settings(), "runs": runs, "compare": cmp}
    )
    assert "| central | 200 |" in text and "1/20.0" in text


def _settings() -> dict[str, Any]:
    return {"robots": 2, "scenario": "s.toml", "duration_s": 10.0, "jitter_ms": 0.0, "bandwidth_kbps": None}


def test_write_report_files(tmp_path: Path) -> None:
    raws = [synthetic_raw("edge", d, up=100, dev=[0.02, 0.01]) for d in (0, 100)]
    report = write_report(tmp_path, raws, command="edgefleet measure x", settings=_settings())
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert on_disk["runs"][1]["delay_ms"] == 100 and len(report["runs"]) == 2
    samples = json.loads((tmp_path / "samples.json").read_text())
    assert len(samples["edge-100ms"]["pose_latency_s"]["r1"]) == 100
    for name in PLOTS:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "edgefleet measure x" in (tmp_path / "report.md").read_text()


def test_recording_counts_latency_route_age_and_deviation() -> None:
    rec = RunRecording(["r1", "r2"])
    t = 10**18
    route = Route("r1", 7, t, 1, [(0.0, 0.0), (10.0, 0.0)], released=2, lease_s=3.0)
    rec.add(KEYS.route("r1"), encode(route), t)
    rec.add(KEYS.pose("r1"), encode(Pose("r1", 1, t, 1.0, 0.5, 0.0)), t + 3 * MS)
    assert not rec.ready()  # r2 has neither pose nor route yet
    rec.add(KEYS.pose("r2"), encode(Pose("r2", 1, t, 5.0, 5.0, 0.0)), t)
    rec.add(KEYS.robot("r2", "cmd"), b"\x80", t)  # a wheel command counts as downlink
    assert rec.ready()
    assert rec.samples["pose_latency_s"]["r1"] == []  # nothing counted before the window
    rec.start_window()
    status = Status("r1", 1, t, "tracking", route_seq=7, route_age_ns=4 * MS)
    rec.add(KEYS.status("r1"), encode(status), t)
    rec.add(KEYS.status("r1"), encode(Status("r1", 2, t, "tracking", route_seq=7, route_age_ns=4 * MS)), t)
    rec.add(KEYS.pose("r1"), encode(Pose("r1", 2, t, 2.0, 0.25, 0.0)), t + 5 * MS)
    rec.add(KEYS.pose("r1"), encode(Pose("r1", 3, t, 3.0, -0.1, 0.0)), t + 5 * MS)
    rec.add(KEYS.status("r1"), encode(Status("r1", 3, t, "recovering", route_seq=7, route_age_ns=4 * MS)), t)
    rec.add(KEYS.pose("r1"), encode(Pose("r1", 4, t, 4.0, 1.0, 0.0)), t + 5 * MS)
    rec.add(KEYS.pose("r1"), b"junk", t)
    rec.add(KEYS.pose("zz"), encode(Pose("zz", 1, t, 0.0, 0.0, 0.0)), t)  # not one of ours
    raw = rec.raw()
    assert raw["topics"]["r1"]["pose"] == {"messages": 4, "bytes": raw["topics"]["r1"]["pose"]["bytes"]}
    assert raw["topics"]["r1"]["status"]["messages"] == 3
    assert raw["samples"]["pose_latency_s"]["r1"] == pytest.approx([0.005, 0.005, 0.005])
    assert raw["samples"]["route_age_s"]["r1"] == [0.004]  # one sample per route
    assert raw["samples"]["lateral_dev_m"]["r1"] == pytest.approx([0.25, 0.1])  # while tracking
    assert raw["samples"]["route_dev_m"]["r1"] == pytest.approx([0.25, 0.1, 1.0])  # recovering too
    assert raw["modes"]["r1"] == {"recovering": 1, "tracking": 2}
    assert rec.undecodable == 1


# --- a short real sweep -------------------------------------------------------------------------------
