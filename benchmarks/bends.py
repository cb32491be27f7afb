"""`edgefleet bench bends`: the path tracker alone through the bends and departures of fleet routes.

A route is a polyline the pilot densifies (0.1 m); the fleet's robots turn at its vertices and set off
from stations with the route's first leg pointing elsewhere. Each case drives one simulated robot (the
fleet's noise model, `AgentConfig`'s perturbation, and a timing jitter: every tick lasts the nominal
50 ms plus an exponential delay of mean `--jitter-ms`, as a loaded host adds) through a route, and
counts the lateral deviation as the fleet's robots do (robot_agent.pilot): in tracking mode, from the
first time within 2 cm on. Each case runs with the heading deviation against the polyline's heading
(`smooth_bends` off) and against the heading the feed-forward turns through (on, the default), over
`--seeds` seeds; the departures also with the tracker's hand-back from recovering at `--rejoin`
fractions of the centre-deviation threshold; two sharp corners soon after a route's start with the
tracker's bend speed cap off (`bend_wheel_share` 0) and on (the default). Reports the worst and the median over the seeds, and the
driving time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import statistics
from pathlib import Path
from typing import Any

import numpy as np

from robot_agent.config import AgentConfig
from robot_agent.control.tracking import PathTracker, TrackerConfig
from robot_agent.kinematics import DiffDriveParams, DiffDriveRobot
from robot_agent.paths import ReferencePath
from robot_agent.pilot import densify

log = logging.getLogger(__name__)

TICK_S = 0.05
BENDS = {  # name: (route, heading at the start, rad)
    "bend 31°": ([(0.0, 0.0), (0.3, 0.0), (1.3, -0.6), (6.0, -0.6)], 0.0),
    "bend 45°": ([(0.0, 0.0), (0.3, 0.0), (1.3, -1.0), (6.0, -1.0)], 0.0),
    "zig-zag 19°": ([(0.0, 0.0), (2.0, 0.7), (4.0, 0.0), (6.0, 0.7), (8.0, 0.0)], 0.33),
}
SHARP = {  # sharp corners soon after a route's start, where the fleet's largest deviations were
    "90° corner 0.25 m ahead": [(0.0, 0.0), (0.25, 0.0), (0.25, -5.0)],
    "135° corner 1 m ahead": [(0.0, 0.0), (1.0, 0.0), (-2.0, -3.0)],
}
DEPARTURE = [(0.0, 0.0), (5.0, 0.0), (5.0, 5.0)]  # a 90° corner after 5 m
DEPARTURE_HEADINGS = (0.3, 1.6, 3.0)  # rad off the first leg at the start


def drive(
    route: list[tuple[float, float]], heading: float, cfg: TrackerConfig, seed: int, jitter_s: float
) -> tuple[float, float]:
    """(worst lateral deviation counted as the fleet counts it, m; driving time, s) of one run."""
    path = ReferencePath(densify(route, 0.1)[0])
    noise = dataclasses.replace(AgentConfig().perturbation, seed=seed)
    robot = DiffDriveRobot(
        params=DiffDriveParams(), perturbation=noise, x=route[0][0], y=route[0][1], theta=heading
    )
    tracker = PathTracker(path, config=cfg)
    delays = np.random.default_rng(seed + 1_000_003)
    settled, worst, t = False, 0.0, 0.0
    for _ in range(int(120 / TICK_S)):
        cmd = tracker.step(*robot.pose)
        if cmd.mode == "arrived":
            break
        if cmd.mode == "tracking":
            lateral = abs(cmd.projection.lateral_dev_m)
            settled = settled or lateral <= 0.02
            worst = max(worst, lateral) if settled else worst
        dt = TICK_S + float(delays.exponential(jitter_s)) if jitter_s > 0 else TICK_S
        robot.step(cmd.v_mps, cmd.w_radps, dt)
        t += dt
    return worst, t


def _case(
    route: list[tuple[float, float]], heading: float, cfg: TrackerConfig, seeds: int, jitter_s: float
) -> dict[str, float]:
    runs = [drive(route, heading, cfg, seed, jitter_s) for seed in range(seeds)]
    worst = [w for w, _ in runs]
    return {
        "worst_cm": round(100 * max(worst), 2),
        "median_cm": round(100 * statistics.median(worst), 2),
        "time_s": round(statistics.fmean(t for _, t in runs), 2),
    }


def measure(seeds: int, jitter_ms: float, rejoin: list[float]) -> list[dict[str, Any]]:
    jitter_s = jitter_ms / 1e3
    rows: list[dict[str, Any]] = []
    for name, (route, heading) in BENDS.items():
        for smooth in (False, True):
            rows.append(
                {
                    "case": name,
                    "smooth_bends": smooth,
                    "rejoin": TrackerConfig().rejoin_lateral_fraction,
                    "bend_wheel_share": TrackerConfig().bend_wheel_share,
                    **_case(route, heading, TrackerConfig(smooth_bends=smooth), seeds, jitter_s),
                }
            )
    default = TrackerConfig()
    for name, route in SHARP.items():
        for share in (0.0, default.bend_wheel_share):
            rows.append(
                {
                    "case": name,
                    "smooth_bends": True,
                    "rejoin": default.rejoin_lateral_fraction,
                    "bend_wheel_share": share,
                    **_case(route, 0.0, TrackerConfig(bend_wheel_share=share), seeds, jitter_s),
                }
            )
    for heading in DEPARTURE_HEADINGS:
        for fraction in rejoin:
            cfg = TrackerConfig(rejoin_lateral_fraction=fraction)
            rows.append(
                {
                    "case": f"departure {heading} rad off, then a 90° corner",
                    "smooth_bends": True,
                    "rejoin": fraction,
                    "bend_wheel_share": TrackerConfig().bend_wheel_share,
                    **_case(DEPARTURE, heading, cfg, seeds, jitter_s),
                }
            )
    return rows


def run(args: argparse.Namespace) -> int:
    if args.seeds < 1 or not args.jitter_ms >= 0 or any(not 0 < f <= 1 for f in args.rejoin):
        log.error("--seeds must be at least 1, --jitter-ms at least 0 and each --rejoin in (0, 1]")
        return 2
    rows = measure(args.seeds, args.jitter_ms, args.rejoin)
    print(
        f"{'case':44s} {'smooth':>6s} {'rejoin':>6s} {'bend':>5s} {'worst cm':>8s} {'median cm':>9s} {'time s':>7s}"
    )
    for r in rows:
        print(
            f"{r['case']:44s} {r['smooth_bends']!s:>6s} {r['rejoin']:6.2f} {r['bend_wheel_share']:5.2f} "
            f"{r['worst_cm']:8.2f} {r['median_cm']:9.2f} {r['time_s']:7.2f}"
        )
    if args.json is not None:
        command = f"edgefleet bench bends --seeds {args.seeds} --jitter-ms {args.jitter_ms:g} --rejoin {','.join(f'{f:g}' for f in args.rejoin)}"
        Path(args.json).write_text(json.dumps({"command": command, "rows": rows}, indent=1) + "\n")
    return 0


__all__ = ["drive", "measure", "run"]
