"""`edgefleet sim`: one robot, offline, tracking a path under perturbations; prints tracking metrics."""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from robot_agent.sim import SimConfig

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--path",
        default="s-curve",
        help="straight | s-curve | figure-8 | a polyline file (x,y lines or JSON)",
    )
    p.add_argument("--speed", type=float, default=0.5, help="reference speed, m/s (default 0.5)")
    p.add_argument("--rate", type=float, default=20.0, help="control rate, Hz (default 20)")
    p.add_argument("--noise-v", type=float, default=0.05, help="white noise σ on commanded v, m/s")
    p.add_argument("--noise-w", type=float, default=0.1, help="white noise σ on commanded ω, rad/s")
    p.add_argument("--slip", type=float, default=0.3, help="wheel-slip disturbance σ on ω, rad/s")
    p.add_argument("--slip-tau", type=float, default=1.0, help="wheel-slip correlation time, s")
    p.add_argument("--delay", type=float, default=0.0, help="actuation delay, s")
    p.add_argument("--initial-offset", type=float, default=0.20, help="start this far left of the path, m")
    p.add_argument("--seeds", type=int, default=1, help="number of seeds to run (worst case is reported)")
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--map", type=Path, default=None, help="a map (.map, .yaml, .toml) to check collisions on")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON here")
    p.add_argument(
        "--plot", type=Path, default=None, help="write a PNG plot here (path vs trajectory, deviation)"
    )


def _check(args: argparse.Namespace) -> str | None:
    positive = {"--speed": args.speed, "--rate": args.rate, "--slip-tau": args.slip_tau}
    for name, value in positive.items():
        if not (math.isfinite(value) and value > 0):
            return f"{name} must be a positive number, got {value}"
    non_negative = {
        "--noise-v": args.noise_v,
        "--noise-w": args.noise_w,
        "--slip": args.slip,
        "--delay": args.delay,
        "--initial-offset": args.initial_offset,
    }
    for name, value in non_negative.items():
        if not (math.isfinite(value) and value >= 0):
            return f"{name} must be a non-negative number, got {value}"
    if args.seeds < 1:
        return f"--seeds must be at least 1, got {args.seeds}"
    return None


def sim_config(args: argparse.Namespace) -> SimConfig:
    """The SimConfig the flags describe."""
    from robot_agent.kinematics import Perturbation
    from robot_agent.sim import SimConfig

    return SimConfig(
        speed_mps=args.speed,
        rate_hz=args.rate,
        initial_offset_m=args.initial_offset,
        perturbation=Perturbation(
            noise_v_mps=args.noise_v,
            noise_w_radps=args.noise_w,
            slip_radps=args.slip,
            slip_tau_s=args.slip_tau,
            delay_s=args.delay,
        ),
    )


def run(args: argparse.Namespace) -> int:
    # heavy imports here, so `edgefleet --help` stays fast
    from robot_agent.paths import PathFileError, named_path
    from robot_agent.sim import metrics, run_once, summarize
    from robot_agent.world import SimWorld
    from shared.maps import MapFormatError, load_map

    problem = _check(args)
    if problem:
        log.error("%s", problem)
        return 2
    try:
        path = named_path(args.path)
    except PathFileError as exc:
        log.error("%s", exc)
        return 2
    world = None
    if args.map is not None:
        try:
            world = SimWorld(load_map(args.map))
        except MapFormatError as exc:
            log.error("%s", exc)
            return 2
    config = sim_config(args)
    from tqdm import tqdm

    traces = {}
    per_seed = []
    seeds = range(args.seed, args.seed + args.seeds)
    for seed in tqdm(seeds, desc=f"sim {path.name}", unit="seed", disable=args.seeds < 2):
        trace = run_once(path, config, seed=seed, world=world)
        traces[seed] = trace
        per_seed.append(metrics(trace, config, seed=seed))
    summary: dict[str, Any] = {
        "path": path.name,
        "path_length_m": path.length_m,
        "speed_mps": args.speed,
        "rate_hz": args.rate,
        "noise_v_mps": args.noise_v,
        "noise_w_radps": args.noise_w,
        "slip_radps": args.slip,
        "slip_tau_s": args.slip_tau,
        "delay_s": args.delay,
        "initial_offset_m": args.initial_offset,
        "settle_band_m": config.settle_band_m,
        **summarize(per_seed),
    }
    _print_summary(summary)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
        log.info("wrote %s", args.json)
    if args.plot:
        _plot(path, traces[summary["worst_seed"]], summary, args.plot)
        log.info("wrote %s", args.plot)
    return 0 if summary["all_arrived"] else 1


def _print_summary(s: dict[str, Any]) -> None:
    n = len(s["seeds"])
    offset_cm = s["initial_offset_m"] * 100
    rows = [
        (
            "max lateral deviation after settling",
            f"{s['max_lateral_dev_m'] * 100:.2f} cm",
            f"worst seed {s['worst_seed']}",
        ),
        ("RMS lateral deviation after settling", f"{s['rms_lateral_dev_m'] * 100:.2f} cm", ""),
        ("max heading deviation after settling", f"{math.degrees(s['max_heading_dev_rad']):.2f} deg", ""),
        (
            f"settling time from {offset_cm:.0f} cm offset",
            f"{s['settle_time_s']:.2f} s",
            f"to within {s['settle_band_m'] * 100:.0f} cm",
        ),
        (
            "decision time (median)",
            f"{s['decision_time_us']:.1f} us",
            f"p99 {s['decision_time_p99_us']:.1f} us",
        ),
        ("arrived on every seed", str(s["all_arrived"]), ""),
        ("collisions", str(s["collisions"]), ""),
    ]
    speed = f"{s['speed_mps']} m/s"
    print(f"path {s['path']} ({s['path_length_m']:.1f} m), {speed}, {s['rate_hz']:g} Hz, {n} seed(s)")
    for label, value, note in rows:
        print(f"  {label:<38} {value:>10}  {note}".rstrip())


def _plot(path: Any, trace: Any, summary: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(9, 8), gridspec_kw={"height_ratios": [3, 2]})
    ax0.plot(path.points[:, 0], path.points[:, 1], "k--", lw=1, label="reference path")
    ax0.plot(trace.x_m, trace.y_m, "C0", lw=1.5, label=f"trajectory (seed {summary['worst_seed']})")
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.set_xlabel("x (m)")
    ax0.set_ylabel("y (m)")
    ax0.legend(loc="best")
    ax0.set_title(f"{path.name}: {summary['speed_mps']} m/s, {summary['rate_hz']:g} Hz control")
    ax1.plot(trace.t_s, trace.lateral_dev_m * 100, "C0", lw=1, label="lateral deviation")
    ax1.axhspan(-5, 5, color="C2", alpha=0.12, label="±5 cm (the method's claim)")
    ax1.axhline(10, color="C3", ls=":", lw=1, label="off-track ±10 cm")
    ax1.axhline(-10, color="C3", ls=":", lw=1)
    seed_row = next(r for r in summary["seeds"] if r["seed"] == summary["worst_seed"])
    if math.isfinite(seed_row["settle_time_s"]):
        ax1.axvline(seed_row["settle_time_s"], color="k", ls="--", lw=0.8, label="settled")
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("lateral deviation (cm)")
    ax1.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
