"""The report of `edgefleet measure`: `report.json`, `samples.json`, `report.md` and the PNG plots in
the output folder, from the raw runs. Plain data in, files out: no processes, no network. Its parts: the
observer's recording of one run (edgefleet.measure_recording), each run's report entry and the comparison
across runs (edgefleet.measure_aggregate), report.md (edgefleet.measure_markdown) and the plots
(edgefleet.measure_plots).

A raw run (what `edgefleet.measure` records over one measurement window of `window_s` seconds)::

    {"mode": "edge" | "central", "delay_ms": float, "jitter_ms": float, "bandwidth_kbps": float | None,
     "robots": [robot id], "robots_per_process": int, "window_s": float, "ready": bool,
     "wire": [{"robots": [robot id], "bytes_up": int, "bytes_down": int}],   # per link emulator, window
     "topics": {robot id: {topic: {"messages": int, "bytes": int}}},        # payloads seen, window
     "samples": {"pose_latency_s" | "route_age_s" | "lateral_dev_m" | "route_dev_m": {robot id: [float]}},
     "modes": {robot id: {status mode: int}},                # pose samples per mode, window
     "edge_metrics": the edge's metrics snapshot at the window's end (edge_server.metrics),
     "monitor": FleetMonitor.summary(), "exit_codes": {process: int | None},
     "cpu_s": {process: float, "observer": float},      # CPU seconds over the window, with descendants
     "load_avg_1min": float,                            # the machine's, mean of the window's two ends
     "robot_loops": {process: {"overruns": int, "rounds": int | None, "tick_cpu_ms": float | None}}}

The last three are the run's context, not its result: every process of the fleet shares this machine's
cores, and a robot tick's CPU time (the same work every run) says how fast the machine was meanwhile.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from edgefleet.measure_aggregate import REQUIRED_FIELDS, aggregate_run, compare, run_name
from edgefleet.measure_markdown import format_markdown
from edgefleet.measure_plots import PLOTS, write_plots
from edgefleet.measure_recording import DOWNLINK_TOPICS, EDGE_SIDE_TOPICS, RunRecording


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
