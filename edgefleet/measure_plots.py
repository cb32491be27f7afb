"""The PNG plots of `edgefleet measure` (`PLOTS`): latency CDFs from the raw runs' samples, wire bytes
per robot per mode, and the tracking deviation against the link delay, from the report's run entries
(edgefleet.measure_aggregate)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from edgefleet.measure_aggregate import flat, run_name

PLOTS = ("latency_cdf.png", "bytes_per_robot.png", "deviation_vs_delay.png")


def write_plots(out_dir: Path, runs: Sequence[dict[str, Any]], raws: Sequence[dict[str, Any]]) -> list[Path]:
    """The PNGs of `PLOTS`: latency CDFs, bytes/s per robot per mode, deviation vs link delay."""
    modes = sorted({r["mode"] for r in runs}, key=lambda m: (m != "edge", m))
    return [
        _save(_latency_cdf(raws), out_dir / PLOTS[0]),
        _save(_bytes_per_robot(runs, modes), out_dir / PLOTS[1]),
        _save(_deviation_vs_delay(runs, modes), out_dir / PLOTS[2]),
    ]


def _latency_cdf(raws: Sequence[dict[str, Any]]) -> Figure:
    fig = Figure(figsize=(12, 4.5))  # a bare Figure draws with Agg: no pyplot state, no display needed
    axes = fig.subplots(1, 2)
    for ax, key, title in (
        (axes[0], "pose_latency_s", "pose, robot → edge (observer on this host)"),
        (axes[1], "route_age_s", "route, edge → robot (robot, offset-corrected)"),
    ):
        for raw in raws:
            values = np.sort(np.asarray(flat(raw.get("samples", {}).get(key)), dtype=float))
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
    return fig


def _bytes_per_robot(runs: Sequence[dict[str, Any]], modes: list[str]) -> Figure:
    delays = sorted({r["delay_ms"] for r in runs})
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
    return fig


def _deviation_vs_delay(runs: Sequence[dict[str, Any]], modes: list[str]) -> Figure:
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
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path


__all__ = ["PLOTS", "write_plots"]
