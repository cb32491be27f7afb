"""The report entry of one `edgefleet measure` run (`aggregate_run`, from the raw run that
edgefleet.measure_report describes) and the comparison across the runs of a sweep (`compare`). Plain
data in, plain data out: rates per robot-second, latency percentiles, deviations, the run's load.
Missing measurements are None, never NaN, so the report stays valid JSON."""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from edgefleet.measure_recording import DOWNLINK_TOPICS, EDGE_SIDE_TOPICS

REQUIRED_FIELDS = (
    "mode",
    "delay_ms",
    "uplink_wire_bytes_per_robot_s",
    "downlink_wire_bytes_per_robot_s",
    "max_lateral_dev_m",
    "pose_latency_p99_s",
    "sighting_to_route_p99_s",
    "collisions",
)
"""Fields every run entry of report.json holds (other tools read them)."""


def _pct(values: Sequence[float], p: float) -> float | None:
    return float(np.percentile(np.asarray(values, dtype=float), p)) if len(values) else None


def _stat(stats: dict[str, Any] | None, key: str) -> float | None:
    v = (stats or {}).get(key)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def flat(per_robot: dict[str, list[float]] | None) -> list[float]:
    """Every robot's samples of one kind in one list."""
    return [v for values in (per_robot or {}).values() for v in values]


def _rms(values: Sequence[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None


def run_name(mode: str, delay_ms: float) -> str:
    """`edge-200ms`: a run's name in file names and tables."""
    return f"{mode}-{delay_ms:g}ms"


def aggregate_run(raw: dict[str, Any]) -> dict[str, Any]:
    """The report entry of one raw run (edgefleet.measure_report): rates per robot-second over the
    window, latency percentiles (s), deviation (m), collisions. Missing measurements are None, never NaN."""
    ids: list[str] = list(raw["robots"])
    window_s = max(1e-9, float(raw["window_s"]))
    samples = raw.get("samples", {})
    edge = raw.get("edge_metrics") or {}
    monitor = raw.get("monitor") or {}
    traffic, per_robot = _traffic(raw, ids, window_s)
    _per_robot_figures(per_robot, samples, edge)
    return {
        "name": run_name(raw["mode"], raw["delay_ms"]),
        "mode": raw["mode"],
        "delay_ms": float(raw["delay_ms"]),
        "jitter_ms": float(raw.get("jitter_ms") or 0.0),
        "bandwidth_kbps": raw.get("bandwidth_kbps"),
        "robots": len(ids),
        "robots_per_process": raw.get("robots_per_process", 1),
        "window_s": window_s,
        "ready": bool(raw.get("ready", True)),
        **traffic,
        **_latencies(samples, edge),
        **_deviation(samples, monitor),
        **_modes(raw),
        **_outcome(raw, edge, monitor),
        **_load(raw, window_s),
        "per_robot": per_robot,
    }


def _traffic(
    raw: dict[str, Any], ids: list[str], window_s: float
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The run's wire and payload rates per robot-second and per topic, and the per-robot entries with
    their own rates (a robot's wire rates only where it was alone behind its emulator)."""
    n = max(1, len(ids))
    wire_up = sum(int(w["bytes_up"]) for w in raw["wire"])
    wire_down = sum(int(w["bytes_down"]) for w in raw["wire"])
    per_robot: dict[str, dict[str, Any]] = {rid: {"topics": {}} for rid in ids}
    for w in raw["wire"]:
        if len(w["robots"]) == 1 and w["robots"][0] in per_robot:  # one robot behind this emulator
            per_robot[w["robots"][0]]["uplink_wire_bytes_per_s"] = w["bytes_up"] / window_s
            per_robot[w["robots"][0]]["downlink_wire_bytes_per_s"] = w["bytes_down"] / window_s

    topics: dict[str, dict[str, float]] = {}
    payload = {"up": 0, "down": 0}
    for rid, by_topic in raw.get("topics", {}).items():
        for topic, c in by_topic.items():
            row = {"messages_per_s": c["messages"] / window_s, "payload_bytes_per_s": c["bytes"] / window_s}
            per_robot.setdefault(rid, {"topics": {}})["topics"][topic] = row
            total = topics.setdefault(topic, {"messages_per_robot_s": 0.0, "payload_bytes_per_robot_s": 0.0})
            total["messages_per_robot_s"] += c["messages"] / window_s / n
            total["payload_bytes_per_robot_s"] += c["bytes"] / window_s / n
            if topic in DOWNLINK_TOPICS:
                payload["down"] += c["bytes"]
            elif topic not in EDGE_SIDE_TOPICS.get(raw["mode"], ()):
                payload["up"] += c["bytes"]
    figures = {
        # wire bytes from the link emulators: everything the robots' sessions sent and received
        "uplink_wire_bytes_per_robot_s": wire_up / window_s / n,
        "downlink_wire_bytes_per_robot_s": wire_down / window_s / n,
        # payload bytes of the per-robot keys that cross the robot's link, as the observer saw them (no
        # Zenoh framing, no other robots' poses that each robot also receives)
        "uplink_payload_bytes_per_robot_s": payload["up"] / window_s / n,
        "downlink_payload_bytes_per_robot_s": payload["down"] / window_s / n,
        "topics": dict(sorted(topics.items())),
    }
    return figures, per_robot


def _per_robot_figures(
    per_robot: dict[str, dict[str, Any]], samples: dict[str, Any], edge: dict[str, Any]
) -> None:
    """Add each robot's latencies, deviation, the edge's traffic counters and clock to its entry."""
    pose_lat = samples.get("pose_latency_s", {})
    route_age = samples.get("route_age_s", {})
    devs = samples.get("lateral_dev_m", {})
    clock = edge.get("clock") or {}
    for rid, entry in per_robot.items():
        entry["pose_latency_p50_s"] = _pct(pose_lat.get(rid, []), 50)
        entry["pose_latency_p99_s"] = _pct(pose_lat.get(rid, []), 99)
        entry["edge_pose_age_p99_s"] = _stat((edge.get("robots", {}).get(rid) or {}).get("pose_age_s"), "p99")
        entry["route_latency_p99_s"] = _pct(route_age.get(rid, []), 99)
        d = devs.get(rid, [])
        entry["lateral_dev_rms_m"] = _rms(d)
        entry["lateral_dev_max_m"] = float(max(d)) if d else None
        entry["edge_traffic"] = (edge.get("robots", {}).get(rid) or {}).get("traffic", {})  # edge's counters
        entry["clock_offset_ns"] = (clock.get(rid) or {}).get("offset_ns")
        entry["clock_rtt_ns"] = (clock.get(rid) or {}).get("rtt_ns")


def _latencies(samples: dict[str, Any], edge: dict[str, Any]) -> dict[str, Any]:
    """One-way latencies, s: poses robot → edge (the edge's pose age, offset-corrected), the same seen by
    the observer on this host, routes edge → robot (Status.route_age_ns); sighting → route and plan time
    from the edge's metrics."""
    all_pose = flat(samples.get("pose_latency_s", {}))
    all_route = flat(samples.get("route_age_s", {}))
    pose_age = edge.get("pose_age_s")
    s2r = (edge.get("sighting_to_route_s") or {}).get("robot")
    s2r_edge = (edge.get("sighting_to_route_s") or {}).get("edge")
    plan = edge.get("plan_time_s")
    return {
        "pose_latency_p50_s": _stat(pose_age, "p50"),
        "pose_latency_p90_s": _stat(pose_age, "p90"),
        "pose_latency_p99_s": _stat(pose_age, "p99"),
        "pose_latency_monitor_p50_s": _pct(all_pose, 50),
        "pose_latency_monitor_p99_s": _pct(all_pose, 99),
        "route_latency_p50_s": _pct(all_route, 50),
        "route_latency_p99_s": _pct(all_route, 99),
        "route_latency_count": len(all_route),
        "sighting_to_route_p50_s": _stat(s2r, "p50"),
        "sighting_to_route_p99_s": _stat(s2r, "p99"),
        "sighting_to_route_count": int((s2r or {}).get("count") or 0),
        "sighting_to_publish_p99_s": _stat(s2r_edge, "p99"),
        "plan_time_p50_s": _stat(plan, "p50"),
        "plan_time_p99_s": _stat(plan, "p99"),
        "plan_count": int((plan or {}).get("count") or 0),
    }


def _deviation(samples: dict[str, Any], monitor: dict[str, Any]) -> dict[str, Any]:
    all_dev = flat(samples.get("lateral_dev_m", {}))
    all_route_dev = flat(samples.get("route_dev_m"))
    return {
        # the tracking deviation, defined as everywhere in edgefleet (`edgefleet sim`, the demo): the
        # simulated robot's true pose against its route while the tracker drives, after it first settled
        # within 2 cm of each new route; each robot measures it on its true pose and reports its maximum
        "max_lateral_dev_m": monitor.get("max_lateral_dev_m"),
        # the observer's view of the same: true poses against the route each robot reported following,
        # sampled at every pose while its status says tracking, route acquisition transients included
        "max_lateral_dev_incl_transients_m": float(max(all_dev)) if all_dev else None,
        "rms_lateral_dev_m": _rms(all_dev),
        "p99_lateral_dev_m": _pct(all_dev, 99),
        "lateral_dev_samples": len(all_dev),
        "max_route_dev_m": float(max(all_route_dev)) if all_route_dev else None,
        "rms_route_dev_m": _rms(all_route_dev),
    }


def _modes(raw: dict[str, Any]) -> dict[str, Any]:
    """The share of the observer's pose samples per status mode."""
    modes: collections.Counter[str] = collections.Counter()
    for by_mode in (raw.get("modes") or {}).values():
        modes.update(by_mode)
    n_mode_samples = sum(modes.values())
    return {
        "mode_fractions": {m: c / n_mode_samples for m, c in sorted(modes.items())},
        "tracking_fraction": modes["tracking"] / n_mode_samples if n_mode_samples else None,
    }


def _outcome(raw: dict[str, Any], edge: dict[str, Any], monitor: dict[str, Any]) -> dict[str, Any]:
    """What the fleet did (collisions, goals, distance), the worst clock offset, rejections, exit codes."""
    clock = edge.get("clock") or {}
    offsets = [abs(int(c["offset_ns"])) for c in clock.values() if isinstance(c.get("offset_ns"), int)]
    collisions_obstacle = int(monitor.get("collisions_obstacle") or 0)
    collisions_robot = int(monitor.get("collisions_robot") or 0)
    return {
        "collisions": collisions_obstacle + collisions_robot,
        "collisions_obstacle": collisions_obstacle,
        "collisions_robot": collisions_robot,
        "goals_reached": int(monitor.get("goals_reached") or 0),
        "distance_m": float(monitor.get("distance_m") or 0.0),  # since the robots started
        "clock_offset_max_abs_ns": max(offsets) if offsets else None,
        "edge_rejected_total": edge.get("rejected_total"),
        "exit_codes": raw.get("exit_codes", {}),
    }


def _load(raw: dict[str, Any], window_s: float) -> dict[str, Any]:
    """The run's context (edgefleet.measure_report): cores per role over the window, the load average,
    the robots' control loops (overruns and rounds summed, tick CPU time averaged over rounds)."""
    cores: dict[str, float] = {}
    for name, seconds in (raw.get("cpu_s") or {}).items():
        role = "robots" if name.startswith("robot") else name
        cores[role] = cores.get(role, 0.0) + float(seconds) / window_s
    loops = list((raw.get("robot_loops") or {}).values())
    timed = [(lp["rounds"], lp["tick_cpu_ms"]) for lp in loops if lp.get("rounds") and lp.get("tick_cpu_ms")]
    rounds = sum(r for r, _ in timed)
    return {
        "cpu_cores": dict(sorted(cores.items())),
        "load_avg_1min": raw.get("load_avg_1min"),
        "robot_loop_overruns": sum(int(lp.get("overruns") or 0) for lp in loops) if loops else None,
        "robot_loop_rounds": rounds if timed else None,
        "robot_tick_cpu_ms": sum(r * ms for r, ms in timed) / rounds if timed else None,
    }


def compare(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """What the sweep shows: per delay the edge/central uplink wire-byte ratio, and per mode the max and
    RMS deviation at every delay relative to the smallest delay's (1.0 = unchanged)."""
    by = {(r["mode"], r["delay_ms"]): r for r in runs}
    ratios = {}
    for delay in sorted({r["delay_ms"] for r in runs}):
        edge, central = by.get(("edge", delay)), by.get(("central", delay))
        if edge and central and central["uplink_wire_bytes_per_robot_s"] > 0:
            ratios[f"{delay:g}"] = (
                edge["uplink_wire_bytes_per_robot_s"] / central["uplink_wire_bytes_per_robot_s"]
            )
    deviation: dict[str, dict[str, Any]] = {}
    for mode in sorted({r["mode"] for r in runs}):
        rows = sorted((r for r in runs if r["mode"] == mode), key=lambda r: r["delay_ms"])
        base = rows[0]
        deviation[mode] = {
            f"{r['delay_ms']:g}": {
                "max_lateral_dev_m": r["max_lateral_dev_m"],
                "rms_lateral_dev_m": r["rms_lateral_dev_m"],
                "max_relative": _ratio(r["max_lateral_dev_m"], base["max_lateral_dev_m"]),
                "rms_relative": _ratio(r["rms_lateral_dev_m"], base["rms_lateral_dev_m"]),
            }
            for r in rows
        }
    return {"uplink_wire_ratio_edge_over_central": ratios, "deviation_vs_delay": deviation}


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else a / b


__all__ = ["REQUIRED_FIELDS", "aggregate_run", "compare", "flat", "run_name"]
