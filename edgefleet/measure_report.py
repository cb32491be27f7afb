"""The report of `edgefleet measure`: the observer's recording of one run (`RunRecording`, fed the
samples of its subscription), its report entry (`aggregate_run`), the comparison across runs, and
`report.json`, `samples.json`, `report.md` and the PNG plots in the output folder. Plain data in, files
out: no processes, no network.

A raw run (what `edgefleet.measure` records over one measurement window of `window_s` seconds)::

    {"mode": "edge" | "central", "delay_ms": float, "jitter_ms": float, "bandwidth_kbps": float | None,
     "robots": [robot id], "robots_per_process": int, "window_s": float, "ready": bool,
     "wire": [{"robots": [robot id], "bytes_up": int, "bytes_down": int}],   # per link emulator, window
     "topics": {robot id: {topic: {"messages": int, "bytes": int}}},        # payloads seen, window
     "samples": {"pose_latency_s" | "route_age_s" | "lateral_dev_m": {robot id: [float]}},
     "edge_metrics": the edge's metrics snapshot at the window's end (edge_server.metrics),
     "monitor": FleetMonitor.summary(), "exit_codes": {process: int | None},
     "cpu_s": {process: float, "observer": float},      # CPU seconds over the window, with descendants
     "load_avg_1min": float,                            # the machine's, mean of the window's two ends
     "robot_loops": {process: {"overruns": int, "rounds": int | None, "tick_cpu_ms": float | None}}}

The last three are the run's context, not its result: every process of the fleet shares this machine's
cores, and a robot tick's CPU time (the same work every run) says how fast the machine was meanwhile.
"""

from __future__ import annotations

import collections
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from edge_server.routes import polyline_project
from shared.codec import DecodeError, decode_for_key
from shared.messages import Pose, Route, Status

DOWNLINK_TOPICS = frozenset({"route", "cmd", "goal"})
"""Per-robot topics that flow edge → robot; the others flow robot → edge, except `EDGE_SIDE_TOPICS`."""
EDGE_SIDE_TOPICS = {"central": frozenset({"sightings"})}
"""Per mode, per-robot topics published on the edge's side (central mode: the controller host turns the
scans into sightings), which never cross a robot's link."""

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

PLOTS = ("latency_cdf.png", "bytes_per_robot.png", "deviation_vs_delay.png")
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
        """The recording's part of a raw run: "topics" and "samples" (module docstring)."""
        return {
            "topics": {
                rid: {t: {"messages": c[0], "bytes": c[1]} for t, c in sorted(by.items())}
                for rid, by in sorted(self.counts.items())
            },
            "samples": self.samples,
            "modes": {rid: dict(sorted(c.items())) for rid, c in sorted(self.mode_counts.items())},
        }


def _pct(values: Sequence[float], p: float) -> float | None:
    return float(np.percentile(np.asarray(values, dtype=float), p)) if len(values) else None


def _stat(stats: dict[str, Any] | None, key: str) -> float | None:
    v = (stats or {}).get(key)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def _flat(per_robot: dict[str, list[float]] | None) -> list[float]:
    return [v for values in (per_robot or {}).values() for v in values]


def _rms(values: Sequence[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None


def run_name(mode: str, delay_ms: float) -> str:
    """`edge-200ms`: a run's name in file names and tables."""
    return f"{mode}-{delay_ms:g}ms"


def aggregate_run(raw: dict[str, Any]) -> dict[str, Any]:
    """The report entry of one raw run (module docstring): rates per robot-second over the window,
    latency percentiles (s), deviation (m), collisions. Missing measurements are None, never NaN."""
    ids: list[str] = list(raw["robots"])
    n = max(1, len(ids))
    window_s = max(1e-9, float(raw["window_s"]))
    samples = raw.get("samples", {})
    edge = raw.get("edge_metrics") or {}
    monitor = raw.get("monitor") or {}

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

    all_pose = _flat(pose_lat)
    all_route = _flat(route_age)
    all_dev = _flat(devs)
    all_route_dev = _flat(samples.get("route_dev_m"))
    modes: collections.Counter[str] = collections.Counter()
    for by_mode in (raw.get("modes") or {}).values():
        modes.update(by_mode)
    n_mode_samples = sum(modes.values())
    pose_age = edge.get("pose_age_s")
    s2r = (edge.get("sighting_to_route_s") or {}).get("robot")
    s2r_edge = (edge.get("sighting_to_route_s") or {}).get("edge")
    plan = edge.get("plan_time_s")
    offsets = [abs(int(c["offset_ns"])) for c in clock.values() if isinstance(c.get("offset_ns"), int)]
    collisions_obstacle = int(monitor.get("collisions_obstacle") or 0)
    collisions_robot = int(monitor.get("collisions_robot") or 0)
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
        # wire bytes from the link emulators: everything the robots' sessions sent and received
        "uplink_wire_bytes_per_robot_s": wire_up / window_s / n,
        "downlink_wire_bytes_per_robot_s": wire_down / window_s / n,
        # payload bytes of the per-robot keys that cross the robot's link, as the observer saw them (no
        # Zenoh framing, no other robots' poses that each robot also receives)
        "uplink_payload_bytes_per_robot_s": payload["up"] / window_s / n,
        "downlink_payload_bytes_per_robot_s": payload["down"] / window_s / n,
        "topics": dict(sorted(topics.items())),
        # one-way latencies, s: poses robot → edge (the edge's pose age, offset-corrected), the same seen by
        # the observer on this host, routes edge → robot (Status.route_age_ns)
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
        "mode_fractions": {m: c / n_mode_samples for m, c in sorted(modes.items())},
        "tracking_fraction": modes["tracking"] / n_mode_samples if n_mode_samples else None,
        "collisions": collisions_obstacle + collisions_robot,
        "collisions_obstacle": collisions_obstacle,
        "collisions_robot": collisions_robot,
        "goals_reached": int(monitor.get("goals_reached") or 0),
        "distance_m": float(monitor.get("distance_m") or 0.0),  # since the robots started
        "clock_offset_max_abs_ns": max(offsets) if offsets else None,
        "edge_rejected_total": edge.get("rejected_total"),
        "exit_codes": raw.get("exit_codes", {}),
        **_load(raw, window_s),
        "per_robot": per_robot,
    }


def _load(raw: dict[str, Any], window_s: float) -> dict[str, Any]:
    """The run's context (module docstring): cores per role over the window, the load average, the
    robots' control loops (overruns and rounds summed, tick CPU time averaged over rounds)."""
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


def write_report(
    out_dir: Path,
    raws: Sequence[dict[str, Any]],
    *,
    command: str,
    settings: dict[str, Any],
    plots: bool = True,
) -> dict[str, Any]:
    """Write report.json, samples.json, report.md and (with `plots`) the PNGs; returns the report."""
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = [aggregate_run(r) for r in raws]
    report = {"command": command, "settings": settings, "runs": runs, "compare": compare(runs)}
    (out_dir / "report.json").write_text(json.dumps(report, indent=2, default=_jsonable) + "\n")
    samples = {run_name(r["mode"], r["delay_ms"]): r.get("samples", {}) for r in raws}
    (out_dir / "samples.json").write_text(json.dumps(samples, default=_jsonable) + "\n")
    if plots:
        write_plots(out_dir, runs, raws)
    (out_dir / "report.md").write_text(format_markdown(report, plots=plots))
    return report


def _jsonable(v: object) -> object:
    if isinstance(v, np.generic):
        return v.item()
    return str(v)


# --- markdown -------------------------------------------------------------------------------------------


def _ms(v: float | None) -> str:
    return "–" if v is None else f"{1000 * v:.1f}"


def _cm(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.1f}"


def _num(v: float | None, fmt: str = ".0f") -> str:
    return "–" if v is None else format(v, fmt)


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def format_markdown(report: dict[str, Any], *, plots: bool = True) -> str:
    """report.md: the command, one table of the headline figures, the per-topic traffic, the comparison."""
    runs = report["runs"]
    s = report["settings"]
    lines = [
        "# edgefleet measure",
        "",
        "```",
        report["command"],
        "```",
        "",
        f"{s.get('robots')} robots on `{s.get('scenario')}`, {s.get('duration_s'):g} s measured per run "
        f"after every robot had its first route; link: jitter {s.get('jitter_ms'):g} ms, bandwidth "
        f"{s.get('bandwidth_kbps') or 'unlimited'} kbit/s, one emulator per robot process; robot "
        f"processes at nice {s.get('robot_nice', 0)}. "
        "Wire bytes are what the link emulators carried (Zenoh framing included, also the other robots' "
        "poses each robot receives); payload bytes are per-robot key payloads. Latencies are one-way, in "
        "ms. `dev max` is the tracking deviation as `edgefleet sim` and the demo define it: the true pose's "
        "distance to the route while the tracker drives, after the robot first settled within 2 cm of each "
        "new route (each robot measures it on its true pose). The observer's columns measure the true pose "
        "against the route the robot reported following at every pose: `dev RMS`, `dev p99` and `+transients "
        "max` while its status says tracking (the approach onto each new route included), `off-route max` "
        "while it moves in any mode (recovery and obstacle avoidance included); tracking % is the share of "
        "poses in tracking mode; driven m counts from the robots' start.",
        "",
        "## Runs",
        "",
    ]
    lines += _table(
        [
            "mode",
            "delay ms",
            "up B/s/robot",
            "down B/s/robot",
            "pose p50",
            "pose p99",
            "route p99",
            "sighting→route p99",
            "plan p50",
            "tracking %",
            "dev RMS cm",
            "dev p99 cm",
            "dev max cm",
            "+transients max cm",
            "off-route max cm",
            "collisions",
            "goals",
            "driven m",
        ],
        (
            [
                r["mode"],
                f"{r['delay_ms']:g}",
                _num(r["uplink_wire_bytes_per_robot_s"]),
                _num(r["downlink_wire_bytes_per_robot_s"]),
                _ms(r["pose_latency_p50_s"]),
                _ms(r["pose_latency_p99_s"]),
                _ms(r["route_latency_p99_s"]),
                _ms(r["sighting_to_route_p99_s"]) + f" (n={r['sighting_to_route_count']})",
                _ms(r["plan_time_p50_s"]),
                _num(None if r["tracking_fraction"] is None else 100 * r["tracking_fraction"]),
                _cm(r["rms_lateral_dev_m"]),
                _cm(r["p99_lateral_dev_m"]),
                _cm(r["max_lateral_dev_m"]),
                _cm(r["max_lateral_dev_incl_transients_m"]),
                _cm(r["max_route_dev_m"]),
                str(r["collisions"]),
                str(r["goals_reached"]),
                _num(r["distance_m"], ".1f"),
            ]
            for r in runs
        ),
    )
    lines += ["", "## Traffic per robot and topic (payload, as the observer saw it)", ""]
    lines += _table(
        ["mode", "delay ms", "topic", "msg/s per robot", "payload B/s per robot"],
        (
            [
                r["mode"],
                f"{r['delay_ms']:g}",
                topic,
                _num(t["messages_per_robot_s"], ".1f"),
                _num(t["payload_bytes_per_robot_s"]),
            ]
            for r in runs
            for topic, t in r["topics"].items()
        ),
    )
    lines += [
        "",
        "## Load (the run's context)",
        "",
        "Cores each process took over the window (the edge with its planner worker, the observer with its "
        "link emulators), the machine's 1-minute load average, and the robot processes' control loops over "
        "their life: rounds that overran their period, and the CPU time of one robot's tick. The same robots "
        "on the same map do about the same work per tick in every run, so a longer tick means the cores "
        "were slower or more contended meanwhile (by this fleet or by other work on the machine).",
        "",
    ]
    roles = sorted({role for r in runs for role in r.get("cpu_cores") or {}})
    lines += _table(
        [
            "mode",
            "delay ms",
            *(f"{role} cores" for role in roles),
            "load avg",
            "robot tick CPU ms",
            "overruns",
        ],
        (
            [
                r["mode"],
                f"{r['delay_ms']:g}",
                *(_num((r.get("cpu_cores") or {}).get(role), ".2f") for role in roles),
                _num(r.get("load_avg_1min"), ".2f"),
                _num(r.get("robot_tick_cpu_ms"), ".3f"),
                "-"
                if r.get("robot_loop_overruns") is None
                else f"{r['robot_loop_overruns']} of {r.get('robot_loop_rounds') or '?'}",
            ]
            for r in runs
        ),
    )
    cmp = report["compare"]
    lines += ["", "## Comparison", ""]
    for delay, ratio in cmp["uplink_wire_ratio_edge_over_central"].items():
        lines.append(f"- uplink wire bytes, edge / central at {delay} ms: {ratio:.3f} (1/{1 / ratio:.1f})")
    for mode, rows in cmp["deviation_vs_delay"].items():
        parts = [
            f"{delay} ms: max {_cm(v['max_lateral_dev_m'])} cm"
            + ("" if v["max_relative"] is None else f" (×{v['max_relative']:.2f})")
            for delay, v in rows.items()
        ]
        lines.append(f"- {mode} mode deviation: " + ", ".join(parts))
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{name}]({name})" for name in PLOTS]
    return "\n".join(lines) + "\n"


# --- plots ----------------------------------------------------------------------------------------------


def write_plots(out_dir: Path, runs: Sequence[dict[str, Any]], raws: Sequence[dict[str, Any]]) -> list[Path]:
    """The PNGs of `PLOTS`: latency CDFs, bytes/s per robot per mode, deviation vs link delay."""
    written = []
    fig = Figure(figsize=(12, 4.5))  # a bare Figure draws with Agg: no pyplot state, no display needed
    axes = fig.subplots(1, 2)
    for ax, key, title in (
        (axes[0], "pose_latency_s", "pose, robot → edge (observer on this host)"),
        (axes[1], "route_age_s", "route, edge → robot (robot, offset-corrected)"),
    ):
        for raw in raws:
            values = np.sort(np.asarray(_flat(raw.get("samples", {}).get(key)), dtype=float))
            if len(values):
                y = np.arange(1, len(values) + 1) / len(values)
                ax.plot(1000 * values, y, label=run_name(raw["mode"], raw["delay_ms"]))
        ax.set_xlabel("one-way latency, ms")
        ax.set_ylabel("fraction of messages")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out_dir / PLOTS[0]))

    delays = sorted({r["delay_ms"] for r in runs})
    modes = sorted({r["mode"] for r in runs}, key=lambda m: (m != "edge", m))
    by = {(r["mode"], r["delay_ms"]): r for r in runs}
    fig = Figure(figsize=(12, 4.5))
    axes = fig.subplots(1, 2)
    width = 0.8 / max(1, len(modes))
    x = np.arange(len(delays))
    for ax, key, title in (
        (axes[0], "uplink_wire_bytes_per_robot_s", "uplink (robot → router)"),
        (axes[1], "downlink_wire_bytes_per_robot_s", "downlink (router → robot)"),
    ):
        for i, mode in enumerate(modes):
            vals = [by[(mode, d)][key] if (mode, d) in by else 0.0 for d in delays]
            ax.bar(x + (i - (len(modes) - 1) / 2) * width, vals, width, label=mode)
        ax.set_xticks(x, [f"{d:g} ms" for d in delays])
        ax.set_xlabel("one-way link delay")
        ax.set_ylabel("wire bytes/s per robot")
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    written.append(_save(fig, out_dir / PLOTS[1]))

    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for i, mode in enumerate(modes):
        rows = sorted((r for r in runs if r["mode"] == mode), key=lambda r: r["delay_ms"])
        for key, style, what in (
            ("max_lateral_dev_m", "-o", "max"),
            ("p99_lateral_dev_m", "-.^", "p99"),
            ("rms_lateral_dev_m", "--s", "RMS"),
        ):
            pts = [(r["delay_ms"], 100 * r[key]) for r in rows if r.get(key) is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), style, color=f"C{i}", label=f"{mode}: {what}")
    ax.set_xlabel("one-way link delay, ms")
    ax.set_ylabel("lateral deviation from the route, cm")
    ax.set_title("tracking deviation vs link delay (while tracking)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    fig.tight_layout()
    written.append(_save(fig, out_dir / PLOTS[2]))
    return written


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path


__all__ = [
    "DOWNLINK_TOPICS",
    "EDGE_SIDE_TOPICS",
    "PLOTS",
    "REQUIRED_FIELDS",
    "RunRecording",
    "aggregate_run",
    "compare",
    "format_markdown",
    "run_name",
    "write_plots",
    "write_report",
]
