"""report.md of `edgefleet measure`: the command, one table of the headline figures, the per-topic
traffic, the run's load and the comparison across runs, rendered from report.json's content alone
(edgefleet.measure_report), so a report can be rendered again from its JSON."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from edgefleet.measure_plots import PLOTS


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
    lines = _intro(report)
    lines += ["## Runs", ""]
    lines += _runs_table(runs)
    lines += ["", "## Traffic per robot and topic (payload, as the observer saw it)", ""]
    lines += _traffic_table(runs)
    lines += _load_section(runs)
    lines += ["", "## Comparison", ""]
    lines += _comparison(report["compare"])
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{name}]({name})" for name in PLOTS]
    return "\n".join(lines) + "\n"


def _intro(report: dict[str, Any]) -> list[str]:
    s = report["settings"]
    return [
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
    ]


_RUN_COLUMNS = (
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
)


def _runs_table(runs: Sequence[dict[str, Any]]) -> list[str]:
    return _table(
        _RUN_COLUMNS,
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


def _traffic_table(runs: Sequence[dict[str, Any]]) -> list[str]:
    return _table(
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


def _load_section(runs: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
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
    return lines + _table(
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


def _comparison(cmp: dict[str, Any]) -> list[str]:
    lines = []
    for delay, ratio in cmp["uplink_wire_ratio_edge_over_central"].items():
        lines.append(f"- uplink wire bytes, edge / central at {delay} ms: {ratio:.3f} (1/{1 / ratio:.1f})")
    for mode, rows in cmp["deviation_vs_delay"].items():
        parts = [
            f"{delay} ms: max {_cm(v['max_lateral_dev_m'])} cm"
            + ("" if v["max_relative"] is None else f" (×{v['max_relative']:.2f})")
            for delay, v in rows.items()
        ]
        lines.append(f"- {mode} mode deviation: " + ", ".join(parts))
    return lines


__all__ = ["format_markdown"]
