"""`edgefleet measure`: what the robot/edge split costs and saves, measured on emulated links.

For every (mode, one-way delay) of the sweep it starts a Zenoh router on a free port, one link emulator
per robot process (in this process's threads: their counters are the robots' true wire bytes each way),
the edge server (and in central mode `edgefleet central`) connected directly to the router, the robots
through their emulators, and an observer session connected directly (edgefleet.measure_fleet). Once
every robot drives its first route it measures for `--duration` seconds, stops everything, and writes
`report.json`, `samples.json`, `report.md` and PNG plots to `--out` (edgefleet.measure_report). This
module holds the flags and the sweep; it imports nothing heavy until the sweep runs.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared.flags import (
    ROBOT_NICE,
    SMALL_WAREHOUSE,
    add_fleet_flag,
    add_robot_nice_flag,
    add_scenario_flag,
    load_scenario_arg,
)
from shared.host import interrupt_on_signals

if TYPE_CHECKING:
    from edgefleet.measure_fleet import RunSettings

log = logging.getLogger(__name__)

DEFAULT_SCENARIO = SMALL_WAREHOUSE
MODES = ("edge", "central")
STARTUP_TIMEOUT_S = 120.0  # cold processes import torch and zenoh: slow on a loaded 2-core machine


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or any(not math.isfinite(v) or v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected finite numbers >= 0, got {text!r}")
    return values


def _modes(text: str) -> list[str]:
    modes = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if not modes or bad:
        raise argparse.ArgumentTypeError(f"modes must be from {','.join(MODES)}, got {text!r}")
    return modes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=4, help="number of robots (default 4)")
    p.add_argument(
        "--duration", "--duration-s", dest="duration_s", type=float, default=30.0, help="s measured per run"
    )
    p.add_argument("--modes", type=_modes, default=list(MODES), help="comma-separated: edge,central")
    p.add_argument(
        "--delays-ms", type=_floats, default=[0.0, 20.0, 50.0, 100.0, 200.0], help="one-way delays swept"
    )
    p.add_argument("--jitter-ms", type=float, default=0.0, help="per-chunk jitter of every link")
    p.add_argument("--bandwidth-kbps", type=float, default=None, help="per link and direction (unlimited)")
    add_scenario_flag(p, default=DEFAULT_SCENARIO)
    p.add_argument(
        "--robots-per-process",
        type=int,
        default=None,
        help="agents per robot process, each process behind its own link (default 1 up to 8 robots, "
        "else the robots spread over one process per CPU)",
    )
    p.add_argument(
        "--others-from",
        choices=("edge", "poses"),
        default="edge",
        help="where the robots learn the other robots' positions: the edge's fleet view (default, as in "
        "the demo), or every robot's pose key (each robot then receives all N - 1 pose streams)",
    )
    add_robot_nice_flag(p)
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="report folder")
    p.add_argument("--seed", type=int, default=0)
    add_fleet_flag(p, default="measure")
    p.add_argument("--startup-timeout-s", type=float, default=STARTUP_TIMEOUT_S)
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from edgefleet.measure_report import write_report
    from shared.transport import init_logging

    loaded = _load_sweep(args)
    if loaded is None:
        return 2
    scenario, ids = loaded
    per = args.robots_per_process or default_robots_per_process(args.robots)
    per = max(1, min(per, args.robots))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    command = "edgefleet measure " + shlex.join(_argv_of(args, per))
    settings_doc = _settings_doc(args, per)
    init_logging()
    logging.getLogger("shared.linkemu").setLevel(logging.WARNING)  # one line per emulator per run is noise
    raws, interrupted, broken = _sweep(args, scenario, ids, per, command, settings_doc)
    if not raws:
        return 130 if interrupted else 1
    report = write_report(out, raws, command=command, settings=settings_doc, plots=not args.no_plots)
    print(_summary_lines(report, out))
    if interrupted:
        return 130
    if broken:
        return 1
    failed = [r["name"] for r in report["runs"] if not r["ready"] or _bad_exit(r)]
    if failed:
        log.error("runs with problems: %s (logs in %s)", ", ".join(failed), out / "logs")
        return 1
    return 0


def _load_sweep(args: argparse.Namespace) -> tuple[Any, list[str]] | None:
    """The scenario and the robots' ids of a sweep whose flags make sense; None (logged) if they do not."""
    from edgefleet.cli import COMMANDS
    from robot_agent.agent_cli import robot_ids

    if args.robots < 1 or not (math.isfinite(args.duration_s) and args.duration_s > 0):
        log.error("--robots must be >= 1 and --duration > 0")
        return None
    if "central" in args.modes and "central" not in COMMANDS:
        log.error("central mode needs the `edgefleet central` command, which this build does not have")
        return None
    scenario = load_scenario_arg(args.scenario, log=log)
    if scenario is None:
        return None
    return scenario, robot_ids(scenario, ids=None, count=args.robots)


def _settings_doc(args: argparse.Namespace, per: int) -> dict[str, Any]:
    """The sweep's settings as the report records them."""
    return {
        "robots": args.robots,
        "duration_s": args.duration_s,
        "modes": args.modes,
        "delays_ms": args.delays_ms,
        "jitter_ms": args.jitter_ms,
        "bandwidth_kbps": args.bandwidth_kbps,
        "scenario": str(args.scenario),
        "robots_per_process": per,
        "others_from": args.others_from,
        "robot_nice": args.robot_nice,
        "seed": args.seed,
    }


def _sweep(
    args: argparse.Namespace,
    scenario: Any,
    ids: list[str],
    per: int,
    command: str,
    settings_doc: dict[str, Any],
) -> tuple[list[dict[str, Any]], bool, bool]:
    """Every (mode, delay) run in turn, the report rewritten (without plots) after each; the raw runs
    that finished, and whether the sweep was interrupted or broken off by a process that died."""
    from tqdm import tqdm

    from edgefleet.measure_fleet import measure_run
    from edgefleet.measure_report import run_name, write_report

    combos = [(m, d) for m in args.modes for d in args.delays_ms]
    raws: list[dict[str, Any]] = []
    interrupted = broken = False
    with interrupt_on_signals():
        bar = tqdm(
            total=len(combos) * args.duration_s,
            unit="s",
            disable=args.quiet,
            mininterval=1.0,
            bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]",
        )
        try:
            for i, (mode, delay) in enumerate(combos):
                bar.set_description(f"run {i + 1}/{len(combos)} {run_name(mode, delay)}")
                settings = _run_settings(args, ids, per, mode, delay)
                raws.append(measure_run(settings, scenario, progress=bar))
                write_report(args.out, raws, command=command, settings=settings_doc, plots=False)
        except KeyboardInterrupt:
            interrupted = True
            log.warning("interrupted: writing the report of the %d finished runs", len(raws))
        except RuntimeError as err:  # a process died or did not start: report the runs that finished
            broken = True
            log.error("%s", err)
        finally:
            bar.close()
    return raws, interrupted, broken


def _run_settings(args: argparse.Namespace, ids: list[str], per: int, mode: str, delay: float) -> RunSettings:
    from edgefleet.measure_fleet import RunSettings
    from edgefleet.measure_report import run_name

    return RunSettings(
        mode=mode,
        delay_ms=delay,
        jitter_ms=args.jitter_ms,
        bandwidth_kbps=args.bandwidth_kbps,
        scenario=args.scenario,
        fleet=args.fleet,
        robot_ids=tuple(ids),
        robots_per_process=per,
        duration_s=args.duration_s,
        seed=args.seed,
        startup_timeout_s=args.startup_timeout_s,
        log_dir=args.out / "logs" / run_name(mode, delay),
        others_from=args.others_from,
        robot_nice=args.robot_nice,
    )


def default_robots_per_process(robots: int, cpus: int | None = None) -> int:
    """1 up to 8 robots (each behind its own link); more are spread evenly over one process per CPU."""
    if robots <= 8:
        return 1
    cpus = max(1, cpus if cpus is not None else os.cpu_count() or 1)
    return -(-robots // cpus)


def _bad_exit(entry: dict[str, Any]) -> bool:
    return any(code not in (0, None, -2, 130) for code in entry["exit_codes"].values())


def _argv_of(args: argparse.Namespace, per: int) -> list[str]:
    """The flags that reproduce this sweep (the report's command line)."""
    argv = ["--robots", str(args.robots), "--duration", f"{args.duration_s:g}"]
    argv += ["--modes", ",".join(args.modes), "--delays-ms", ",".join(f"{d:g}" for d in args.delays_ms)]
    if args.jitter_ms:
        argv += ["--jitter-ms", f"{args.jitter_ms:g}"]
    if args.bandwidth_kbps is not None:
        argv += ["--bandwidth-kbps", f"{args.bandwidth_kbps:g}"]
    if args.scenario != DEFAULT_SCENARIO:
        argv += ["--scenario", str(args.scenario)]
    if args.robots_per_process is not None:
        argv += ["--robots-per-process", str(per)]
    if args.others_from != "edge":
        argv += ["--others-from", args.others_from]
    if args.robot_nice != ROBOT_NICE:
        argv += ["--robot-nice", str(args.robot_nice)]
    if args.seed:
        argv += ["--seed", str(args.seed)]
    return [*argv, "--out", str(args.out)]


def _summary_lines(report: dict[str, Any], out: Path) -> str:
    lines = [f"measure: {len(report['runs'])} runs, report in {out / 'report.md'}"]
    for r in report["runs"]:
        dev = r["max_lateral_dev_m"]
        p99 = r["pose_latency_p99_s"]
        lines.append(
            f"  {r['name']:<14} up {r['uplink_wire_bytes_per_robot_s']:8.0f} B/s/robot  "
            f"down {r['downlink_wire_bytes_per_robot_s']:8.0f} B/s/robot  "
            f"pose p99 {'-' if p99 is None else f'{1000 * p99:.1f} ms':>9}  "
            f"max dev {'-' if dev is None else f'{100 * dev:.1f} cm':>8}  collisions {r['collisions']}"
        )
    for delay, ratio in report["compare"]["uplink_wire_ratio_edge_over_central"].items():
        lines.append(f"  uplink wire bytes edge/central at {delay} ms: {ratio:.3f}")
    return "\n".join(lines)


__all__ = ["add_arguments", "default_robots_per_process", "run"]
