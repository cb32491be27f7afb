"""`edgefleet measure`: what the robot/edge split costs and saves, measured on emulated links.

For every (mode, one-way delay) of the sweep it starts a Zenoh router on a free port, one link emulator
per robot process (in this process's threads: their counters are the robots' true wire bytes each way),
the edge server (and in central mode `edgefleet central`) connected directly to the router, the robots
through their emulators, and an observer session connected directly. Once every robot drives its first
route it measures for `--duration` seconds, stops everything, and writes `report.json`, `samples.json`,
`report.md` and PNG plots to `--out` (edgefleet.measure_report).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shlex
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edgefleet.demo import ROBOT_NICE, add_robot_nice_flag

log = logging.getLogger(__name__)

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "warehouse-small.toml"
MODES = ("edge", "central")
STARTUP_TIMEOUT_S = 120.0  # cold processes import torch and zenoh: slow on a loaded 2-core machine
POLL_S = 0.05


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
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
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
    p.add_argument("--fleet", default="measure")
    p.add_argument("--startup-timeout-s", type=float, default=STARTUP_TIMEOUT_S)
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


@dataclass(frozen=True)
class RunSettings:
    """One run of the sweep."""

    mode: str
    delay_ms: float
    jitter_ms: float
    bandwidth_kbps: float | None
    scenario: Path
    fleet: str
    robot_ids: tuple[str, ...]
    robots_per_process: int
    duration_s: float
    seed: int
    startup_timeout_s: float
    log_dir: Path
    listed_ids: frozenset[str] = frozenset()  # the scenario's own robots (the others get spawned starts)
    others_from: str = "edge"  # `edgefleet robot --others-from`
    robot_nice: int = 0  # the robot processes' `nice` (the simulated robots yield the cores to the rest)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def measure_run(settings: RunSettings, scenario: Any, *, progress: Any = None) -> dict[str, Any]:
    """Start the fleet of one run, measure it for `settings.duration_s`, stop it; returns the raw run
    (edgefleet.measure_report). Every process and emulator is stopped before this returns or raises."""
    from edgefleet.demo import Children, free_port
    from edgefleet.measure_report import RunRecording
    from edgefleet.monitor import FleetMonitor
    from shared.gcpause import freeze_startup_heap
    from shared.keys import Keys
    from shared.linkemu import LinkEmulator, LinkProfile
    from shared.procstat import loop_overruns, loop_summary, tree_cpu_delta_s, tree_cpu_s
    from shared.transport import ConnectionConfig, Inbox, Received, open_transport

    s = settings
    s.log_dir.mkdir(parents=True, exist_ok=True)
    children = Children(log_dir=s.log_dir)
    metrics_file = s.log_dir / "edge-metrics.json"
    emulators: list[tuple[list[str], LinkEmulator]] = []
    transport = None
    handles: list[Any] = []  # closed before the session: the monitor and the subscription
    ids = list(s.robot_ids)
    recording = RunRecording(ids)
    inbox: Inbox[Received] = Inbox(maxlen=200_000)
    raw: dict[str, Any] = {
        "mode": s.mode,
        "delay_ms": s.delay_ms,
        "jitter_ms": s.jitter_ms,
        "bandwidth_kbps": s.bandwidth_kbps,
        "robots": ids,
        "robots_per_process": s.robots_per_process,
        "ready": False,
        "window_s": 0.0,
        "wire": [],
        "log_dir": str(s.log_dir),
    }
    try:
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        ready_file = s.log_dir / "router.ready"
        ready_file.unlink(missing_ok=True)
        children.start("router", ["router", "--listen", endpoint, "--ready-file", str(ready_file)])
        if not _wait(ready_file.exists, 30.0, "the router to listen", children):
            raise RuntimeError(f"the router did not listen on {endpoint} within 30 s (logs in {s.log_dir})")
        common = ["--scenario", str(s.scenario), "--fleet", s.fleet]
        edge_argv = ["edge", *common, "--seed", str(s.seed), "--connect", endpoint]
        children.start("edge", [*edge_argv, "--metrics-json", str(metrics_file)])
        if s.mode == "central":
            children.start("central", ["central", *common, "--connect", endpoint])
        for k in range(0, len(ids), s.robots_per_process):
            group = ids[k : k + s.robots_per_process]
            profile = LinkProfile(
                delay_ms=s.delay_ms, jitter_ms=s.jitter_ms, bandwidth_kbps=s.bandwidth_kbps, seed=s.seed + k
            )
            emu = LinkEmulator(upstream=("127.0.0.1", port), profile=profile)
            link = f"tcp/127.0.0.1:{emu.start()}"
            emulators.append((group, emu))
            argv = [
                "robot",
                *common,
                "--connect",
                link,
                "--seed",
                str(s.seed + k),
                "--others-from",
                s.others_from,
            ]
            whole = len(group) == len(ids)
            if whole:
                argv += ["--count", str(len(ids))]
            else:  # the start cells `--count` would give them: skip those of the earlier groups' extras
                argv += [a for r in group for a in ("--id", r)]
                argv += ["--spawn-offset", str(sum(1 for r in ids[:k] if r not in s.listed_ids))]
            if s.mode == "central":
                argv += ["--control", "central"]
            children.start("robot-" + ("all" if whole else "-".join(group)), argv, nice=s.robot_nice)
        transport = open_transport(ConnectionConfig(mode="client", connect=(endpoint,)))
        monitor = FleetMonitor(transport, s.fleet, scenario, ids)
        handles.append(monitor)
        handles.append(transport.subscribe(f"{Keys(s.fleet).prefix}/robot/*/*", inbox))

        def poll() -> bool:
            monitor.poll()
            for sample in inbox.drain():
                recording.add(sample.key, sample.payload, sample.received_ns)
            return recording.ready()

        raw["ready"] = _wait(poll, s.startup_timeout_s, "every robot's first route", children)
        if not raw["ready"]:
            log.warning(
                "%s %g ms: not every robot had a route after %.0f s (poses %s, routes %s); measuring anyway",
                s.mode,
                s.delay_ms,
                s.startup_timeout_s,
                sorted(recording.seen_pose),
                sorted(recording.seen_downlink),
            )
        poll()
        freeze_startup_heap()  # this process carries the links (its emulators): no long collections
        recording.start_window()
        wire0 = [emu.stats() for _, emu in emulators]
        # what each process (with its descendants: the edge's planner worker) and this observer, which
        # carries the link emulators, take of the cores, and the machine's load: the run's context
        cpu0 = {name: tree_cpu_s(proc.pid) for name, proc in children.procs}
        observer0, load0 = time.process_time(), os.getloadavg()[0]
        t0 = last = time.monotonic()
        while (now := time.monotonic()) - t0 < s.duration_s:
            poll()
            if progress is not None:
                progress.update(now - last)
            last = now
            if dead := children.failed():
                log.error(
                    "%s %g ms: a process exited early: %s (logs in %s)", s.mode, s.delay_ms, dead, s.log_dir
                )
                raw["failed"] = dead
                break
            time.sleep(POLL_S)
        poll()
        wire1 = [emu.stats() for _, emu in emulators]
        raw["window_s"] = time.monotonic() - t0
        raw["cpu_s"] = {
            name: tree_cpu_delta_s(cpu0.get(name, {}), tree_cpu_s(proc.pid)) for name, proc in children.procs
        }
        raw["cpu_s"]["observer"] = time.process_time() - observer0
        raw["load_avg_1min"] = (load0 + os.getloadavg()[0]) / 2
        if progress is not None:
            progress.update(max(0.0, s.duration_s - (last - t0)))
        raw["wire"] = [
            {
                "robots": group,
                "bytes_up": after["bytes_up"] - before["bytes_up"],
                "bytes_down": after["bytes_down"] - before["bytes_down"],
            }
            for (group, _), before, after in zip(emulators, wire0, wire1, strict=True)
        ]
        raw["edge_metrics"] = monitor.query_metrics()
        raw["monitor"] = monitor.summary(duration_s=raw["window_s"])
        raw["undecodable"] = recording.undecodable
        raw.update(recording.raw())
    finally:
        for handle in reversed(handles):
            handle.close()
        if transport is not None:
            transport.close()
        raw["exit_codes"] = children.stop()
        for _, emu in emulators:
            emu.stop()
        raw["robot_loops"] = {}  # each robot process's control loop over its life (its log's summary)
        for name, _ in children.procs:
            path = s.log_dir / f"{name}.log"
            if name.startswith("robot") and path.exists():
                text = path.read_text(errors="replace")
                summary = loop_summary(text)
                raw["robot_loops"][name] = {
                    "overruns": loop_overruns(text),
                    "rounds": summary.rounds if summary else None,
                    "tick_cpu_ms": summary.tick_cpu_ms if summary else None,
                }
    if not raw.get("edge_metrics") and metrics_file.exists():  # the edge did not answer: its last word
        raw["edge_metrics"] = json.loads(metrics_file.read_text())
    return raw


def _wait(cond: Any, timeout_s: float, what: str, children: Any) -> bool:
    """Poll `cond` until true (True) or `timeout_s` passes (False); raises RuntimeError if a child died."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        if dead := children.failed():
            raise RuntimeError(
                f"waiting for {what}: a process exited early: {dead} (logs in {children.log_dir})"
            )
        time.sleep(POLL_S)
    return bool(cond())


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from edgefleet.cli import COMMANDS
    from edgefleet.measure_report import run_name, write_report
    from robot_agent.agent_cli import robot_ids
    from shared.maps import MapFormatError
    from shared.maps.scenario import load_scenario
    from shared.transport import init_logging

    if args.robots < 1 or not (math.isfinite(args.duration_s) and args.duration_s > 0):
        log.error("--robots must be >= 1 and --duration > 0")
        return 2
    if "central" in args.modes and "central" not in COMMANDS:
        log.error("central mode needs the `edgefleet central` command, which this build does not have")
        return 2
    try:
        scenario = load_scenario(args.scenario)
        ids = robot_ids(scenario, ids=None, count=args.robots)
    except (OSError, MapFormatError, ValueError) as err:
        log.error("cannot load scenario: %s", err)
        return 2
    per = args.robots_per_process or default_robots_per_process(args.robots)
    per = max(1, min(per, args.robots))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    command = "edgefleet measure " + shlex.join(_argv_of(args, per))
    settings_doc = {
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
    init_logging()
    logging.getLogger("shared.linkemu").setLevel(logging.WARNING)  # one line per emulator per run is noise
    # explicit for SIGINT too: a process started in the background inherits SIGINT ignored
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    combos = [(m, d) for m in args.modes for d in args.delays_ms]
    raws: list[dict[str, Any]] = []
    bar = tqdm(
        total=len(combos) * args.duration_s,
        unit="s",
        disable=args.quiet,
        mininterval=1.0,
        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]",
    )
    interrupted = broken = False
    try:
        for i, (mode, delay) in enumerate(combos):
            bar.set_description(f"run {i + 1}/{len(combos)} {run_name(mode, delay)}")
            settings = RunSettings(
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
                log_dir=out / "logs" / run_name(mode, delay),
                listed_ids=frozenset(r.robot_id for r in scenario.robots),
                others_from=args.others_from,
                robot_nice=args.robot_nice,
            )
            raws.append(measure_run(settings, scenario, progress=bar))
            write_report(out, raws, command=command, settings=settings_doc, plots=False)
    except KeyboardInterrupt:
        interrupted = True
        log.warning("interrupted: writing the report of the %d finished runs", len(raws))
    except RuntimeError as err:  # a process died or did not start: report the runs that finished
        broken = True
        log.error("%s", err)
    finally:
        bar.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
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


__all__ = ["RunSettings", "measure_run"]
