"""The single-robot offline simulation: one robot tracks a reference path under perturbations.

Used by `edgefleet sim`: it drives the on-board stack (kinematics, perturbations, fuzzy tracker) at a
fixed control rate, records ground truth, and reduces it to tracking metrics.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from robot_agent.control.tracking import PathTracker, TrackerConfig
from robot_agent.kinematics import DiffDriveParams, DiffDriveRobot, Perturbation
from robot_agent.paths import ReferencePath
from robot_agent.world import SimWorld


@dataclass(frozen=True)
class SimConfig:
    """One tracking run. Rates in Hz, speeds in m/s, the initial offset to the left of the path."""

    speed_mps: float = 0.5
    rate_hz: float = 20.0
    initial_offset_m: float = 0.20
    settle_band_m: float = 0.02  # settled once |lateral deviation| first falls within this band
    max_time_factor: float = 3.0  # give up after this many times the nominal driving time
    perturbation: Perturbation = field(default_factory=Perturbation)


@dataclass
class SimTrace:
    """Ground-truth time series of one run. Every array has shape (T,)."""

    t_s: npt.NDArray[np.float64]
    x_m: npt.NDArray[np.float64]
    y_m: npt.NDArray[np.float64]
    heading_rad: npt.NDArray[np.float64]
    lateral_dev_m: npt.NDArray[np.float64]
    heading_dev_rad: npt.NDArray[np.float64]
    tracking: npt.NDArray[np.bool_]  # the fuzzy controller was in charge at this tick
    decision_ns: npt.NDArray[np.int64]
    collisions: int
    arrived: bool


@dataclass(frozen=True)
class TrackingMetrics:
    """What a run shows. Deviations are measured after settling."""

    seed: int
    max_lateral_dev_m: float
    rms_lateral_dev_m: float
    max_heading_dev_rad: float
    settle_time_s: float  # from the start (with its initial offset) to the first entry into the band
    decision_time_us: float  # median wall time of one tracker decision
    decision_time_p99_us: float
    arrived: bool
    duration_s: float
    collisions: int
    off_track_ticks: int  # ticks in recovery after settling


def run_once(
    path: ReferencePath,
    config: SimConfig,
    *,
    seed: int = 0,
    params: DiffDriveParams | None = None,
    world: SimWorld | None = None,
) -> SimTrace:
    """Simulate one robot from the path start (shifted left by the initial offset) to its end."""
    params = params or DiffDriveParams()
    pert = Perturbation(**{**asdict(config.perturbation), "seed": seed})
    x0, y0, h0 = path.start_pose
    x0 -= config.initial_offset_m * math.sin(h0)
    y0 += config.initial_offset_m * math.cos(h0)
    robot = DiffDriveRobot(params=params, perturbation=pert, x=x0, y=y0, theta=h0)
    tracker = PathTracker(path, params=params, config=TrackerConfig(speed_mps=config.speed_mps))
    dt = 1.0 / config.rate_hz
    max_steps = int(config.max_time_factor * (path.length_m / config.speed_mps + 5.0) / dt)
    rows: list[tuple[float, ...]] = []
    decisions: list[int] = []
    collisions = 0
    in_collision = False
    arrived = False
    for k in range(max_steps):
        x, y, th = robot.pose
        cmd = tracker.step(x, y, th)
        rows.append(
            (k * dt, x, y, th, cmd.projection.lateral_dev_m, cmd.heading_dev_rad, cmd.mode == "tracking")
        )
        decisions.append(cmd.decision_ns)
        if cmd.mode == "arrived":
            arrived = True
            break
        robot.step(cmd.v_mps, cmd.w_radps, dt)
        if world is not None:
            hit = world.collides(*robot.pose[:2], params.radius_m)
            collisions += int(hit and not in_collision)  # count entries into contact, not ticks
            in_collision = hit
    arr = np.array(rows, dtype=float)
    return SimTrace(
        t_s=arr[:, 0],
        x_m=arr[:, 1],
        y_m=arr[:, 2],
        heading_rad=arr[:, 3],
        lateral_dev_m=arr[:, 4],
        heading_dev_rad=arr[:, 5],
        tracking=arr[:, 6].astype(bool),
        decision_ns=np.array(decisions, dtype=np.int64),
        collisions=collisions,
        arrived=arrived,
    )


def metrics(trace: SimTrace, config: SimConfig, *, seed: int) -> TrackingMetrics:
    """Reduce a trace to tracking metrics; deviations count from the first entry into the settle band."""
    inside = np.flatnonzero(np.abs(trace.lateral_dev_m) <= config.settle_band_m)
    if len(inside) == 0:
        settle_idx, settle_t = len(trace.t_s), math.inf
    else:
        settle_idx, settle_t = int(inside[0]), float(trace.t_s[inside[0]])
    lat = trace.lateral_dev_m[settle_idx:]
    head = trace.heading_dev_rad[settle_idx:]
    dec_us = trace.decision_ns / 1e3
    return TrackingMetrics(
        seed=seed,
        max_lateral_dev_m=float(np.max(np.abs(lat))) if len(lat) else math.inf,
        rms_lateral_dev_m=float(np.sqrt(np.mean(lat**2))) if len(lat) else math.inf,
        max_heading_dev_rad=float(np.max(np.abs(head))) if len(head) else math.inf,
        settle_time_s=settle_t,
        decision_time_us=float(np.median(dec_us)),
        decision_time_p99_us=float(np.percentile(dec_us, 99)),
        arrived=trace.arrived,
        duration_s=float(trace.t_s[-1]),
        collisions=trace.collisions,
        off_track_ticks=int(np.sum(~trace.tracking[settle_idx:])) - int(trace.arrived),
    )


def summarize(per_seed: list[TrackingMetrics]) -> dict[str, Any]:
    """Worst case over the seeds (the issue's contract keys), the median decision time, and per-seed rows."""
    worst = max(per_seed, key=lambda m: m.max_lateral_dev_m)
    return {
        "max_lateral_dev_m": worst.max_lateral_dev_m,
        "rms_lateral_dev_m": max(m.rms_lateral_dev_m for m in per_seed),
        "max_heading_dev_rad": max(m.max_heading_dev_rad for m in per_seed),
        "settle_time_s": max(m.settle_time_s for m in per_seed),
        "decision_time_us": float(np.median([m.decision_time_us for m in per_seed])),
        "decision_time_p99_us": max(m.decision_time_p99_us for m in per_seed),
        "worst_seed": worst.seed,
        "all_arrived": all(m.arrived for m in per_seed),
        "collisions": sum(m.collisions for m in per_seed),
        "seeds": [asdict(m) for m in per_seed],
    }
