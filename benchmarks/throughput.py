"""`edgefleet bench throughput`: lifelong pick-and-drop at density (issue 21).

For each scenario, fleet size N and planner it runs a Zenoh router, the edge server (with its task
generator: every robot alternates pick-ups and drop-offs for as long as it runs) and the N robots in
`--processes` robot processes on 127.0.0.1, waits until every robot is seen, then watches the fleet for
`--duration-min` from its own session (benchmarks.throughput_watch: gaps, near misses, collisions,
deadlocks, time shares, tasks, and the goal→route and sighting→route latencies of the routes it sees
arrive, from the robots' true poses and statuses) and stops everything. The edge's metrics give the
planner's tick time and batch sizes (and its own latency figures, which include its start-up).

After the runs, each task's free-flow time is computed from the map alone: the exact shortest path
(`visibility`, inflated by the robot's radius) from where the task began to its goal at the cruise
speed, plus its turns at `--turn-rate`. Writes `--json F` (one entry per run, rewritten after each run),
and with `--out DIR` `throughput.md`'s tables and plots (benchmarks.throughput_report).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from benchmarks.cli import LOOP_PRIORITY, NET_PRIORITY
from benchmarks.throughput_pallets import pallet_positions, pallet_scenario
from benchmarks.throughput_row import control_loops, edge_stats, one_line
from benchmarks.throughput_watch import Task, ThroughputWatch, WatchConfig, turn_angles_rad
from edgefleet.procs import Children, free_port, wait_for_port
from shared.flags import loop_priority_problem
from shared.maps.scenario import DEFAULT_ROBOT_RADIUS_M, Scenario, load_scenario

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[1]
FLEET = "demo"
STARTUP_S = 180.0
POLL_S = 0.1


@dataclass(frozen=True)
class RunSpec:
    """One run: a scenario, a fleet size and a planner."""

    scenario: Path
    robots: int
    planner: str
    duration_s: float
    processes: int
    seed: int
    safety_m: float
    cruise_speed_mps: float
    turn_rate_radps: float
    resolution: bool = True  # the edge resolves deadlocks (edge_server.deadlock)
    pallets: int = 0  # hidden pallets the robots discover (benchmarks.throughput_pallets)
    others_from: str = "edge"  # the robots' --others-from
    net_priority: int = 0  # every process's --net-priority (0: normal)
    loop_priority: int = 0  # the robots' --loop-priority (0: normal), their loops phased k/K


def run(args: argparse.Namespace) -> int:
    from edge_server.planning import planner_names

    unknown = [p for p in args.planners if p not in planner_names()]
    if unknown:
        log.error("--planners: unknown %s (known: %s)", ", ".join(unknown), ", ".join(planner_names()))
        return 2
    problem = loop_priority_problem(args.loop_priority, args.net_priority)
    if problem:
        log.error("%s", problem)
        return 2
    if args.pallets < 0:
        log.error("--pallets must be 0 or more, got %d", args.pallets)
        return 2
    for path in args.scenarios:
        try:
            scenario = load_scenario(path)
        except (OSError, ValueError) as err:
            log.error("--scenarios: %s: %s", path, err)
            return 2
        try:
            pallet_positions(scenario, args.pallets, seed=args.seed, safety_m=args.safety_m)
        except ValueError as err:
            log.error("--pallets %d: %s", args.pallets, err)
            return 2
    specs = [
        RunSpec(
            scenario=path,
            robots=n,
            planner=planner,
            duration_s=args.duration_min * 60.0,
            processes=args.processes or min(n, os.cpu_count() or 1),
            seed=args.seed,
            safety_m=args.safety_m,
            cruise_speed_mps=args.cruise_speed,
            turn_rate_radps=args.turn_rate,
            resolution=resolution,
            pallets=args.pallets,
            others_from=args.others_from,
            net_priority=args.net_priority,
            loop_priority=args.loop_priority,
        )
        for path in args.scenarios
        for n in args.robots
        for planner in args.planners
        for resolution in args.resolution
    ]
    from shared.host import interrupt_on_signals

    doc: dict[str, Any] = {"config": _config(args), "runs": []}
    try:
        with interrupt_on_signals():  # SIGTERM too: each run's `finally` stops its children
            code = _sweep(specs, doc, args)
    except KeyboardInterrupt:
        log.warning("interrupted: the runs done so far are in %s", args.json or "no file (no --json)")
        return 130
    if code == 0 and args.out:
        from benchmarks.throughput_report import write_report

        write_report(doc, args.out)
    return code


def _sweep(specs: list[RunSpec], doc: dict[str, Any], args: argparse.Namespace) -> int:
    for i, spec in enumerate(specs, 1):
        log.info(
            "run %d/%d: %s, %d robots, %s, %.1f min",
            i,
            len(specs),
            spec.scenario.stem,
            spec.robots,
            coordination(spec),
            spec.duration_s / 60,
        )
        try:
            row = run_one(spec, quiet=args.quiet)
        except RuntimeError as err:
            log.error("run %d/%d failed: %s", i, len(specs), err)
            return 1
        doc["runs"].append(row)
        log.info("%s", one_line(row))
        if args.json:
            args.json.write_text(json.dumps(doc, indent=2) + "\n")  # kept after every run: long sweeps
    return 0


def _config(args: argparse.Namespace) -> dict[str, Any]:
    command = "edgefleet bench throughput " + " ".join(
        [
            "--robots " + ",".join(map(str, args.robots)),
            f"--duration-min {args.duration_min:g}",
            "--planners " + ",".join(args.planners),
            *(
                ["--resolution " + ",".join("on" if r else "off" for r in args.resolution)]
                if args.resolution != [True]
                else []
            ),
            "--scenarios " + ",".join(_shown(p) for p in args.scenarios),
            *([f"--processes {args.processes}"] if args.processes else []),
            f"--pallets {args.pallets}",
            *([f"--seed {args.seed}"] if args.seed else []),
            *([f"--others-from {args.others_from}"] if args.others_from != "edge" else []),
            *([f"--net-priority {args.net_priority}"] if args.net_priority != NET_PRIORITY else []),
            *([f"--loop-priority {args.loop_priority}"] if args.loop_priority != LOOP_PRIORITY else []),
        ]
    )
    return {
        "command": command,
        "host": f"{platform.node() or 'host'} ({os.cpu_count()} CPUs, {platform.machine()})",
        "safety_m": args.safety_m,
        "cruise_speed_mps": args.cruise_speed,
        "turn_rate_radps": args.turn_rate,
        "pallets": args.pallets,
        "host_tuning": {k: getattr(args, k) for k in ("others_from", "net_priority", "loop_priority")},
        "deadlock": {"progress_m": WatchConfig.deadlock_m, "window_s": WatchConfig.deadlock_s},
    }


def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


# ---- one run ------------------------------------------------------------------------------------------
def run_one(spec: RunSpec, *, quiet: bool = True) -> dict[str, Any]:
    """One run (the module docstring); its row. RuntimeError when the fleet does not come up or a
    process dies (its logs are named)."""
    from edgefleet.monitor import FleetMonitor
    from shared.transport import ConnectionConfig, open_transport

    children = Children()
    floor = pallet_scenario(
        spec.scenario, spec.pallets, children.log_dir, seed=spec.seed, safety_m=spec.safety_m
    )
    scenario = load_scenario(floor)
    ids = _robot_ids(scenario, spec.robots)
    transport = None
    try:
        endpoint = _start(spec, floor, scenario, children)
        transport = open_transport(ConnectionConfig(mode="client", connect=(endpoint,)))
        monitor = FleetMonitor(transport, FLEET, scenario, ids)
        watch = ThroughputWatch(
            _radii(scenario, ids),
            cfg=WatchConfig(safety_m=spec.safety_m),
            parking=tuple(s.position for s in scenario.parking),
        )
        monitor.add_listener(watch.on_message)
        _wait_seen(monitor, watch, children, spec.robots)
        watch.start(time.time_ns())
        t0 = time.monotonic()
        with tqdm(
            total=round(spec.duration_s),
            unit="s",
            disable=quiet,
            mininterval=5.0,
            desc=f"N={spec.robots} {spec.planner}",
        ) as bar:
            while (elapsed := time.monotonic() - t0) < spec.duration_s:
                _poll(monitor, watch, children)
                bar.update(int(elapsed) - bar.n)
                time.sleep(POLL_S)
        _poll(monitor, watch, children)
        watch.finish(time.time_ns())
        metrics = monitor.query_metrics()
        elapsed_s = time.monotonic() - t0
    finally:
        if transport is not None:
            transport.close()
        codes = children.stop()
    # a process that died during the run failed it (`_poll`); one that only failed to stop cleanly
    # (killed after its grace, or an error code at exit) leaves a whole measurement: kept, and said
    bad = {name: c for name, c in codes.items() if c not in (0, None)}
    if bad:
        log.warning("processes did not stop cleanly: %s (logs: %s)", bad, children.log_dir)
    row = _row(spec, scenario, watch, metrics, elapsed_s)
    row["shutdown_exit_codes"] = bad
    row["control_loops"] = control_loops(children.log_dir)
    return row


def _robot_ids(scenario: Scenario, n: int) -> list[str]:
    from benchmarks.fleet import fleet_ids

    return fleet_ids(scenario, n)


def _radii(scenario: Scenario, ids: list[str]) -> dict[str, float]:
    listed = {r.robot_id: r.radius_m for r in scenario.robots}
    return {rid: listed.get(rid, DEFAULT_ROBOT_RADIUS_M) for rid in ids}


def _start(spec: RunSpec, floor: Path, scenario: Scenario, children: Children) -> str:
    from benchmarks.fleet import robot_groups

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    net = ["--net-priority", str(spec.net_priority)] if spec.net_priority else []
    children.start("router", ["router", "--listen", endpoint, *net])
    if not wait_for_port(port, 15):
        raise RuntimeError(f"the router did not listen on {endpoint} (logs: {children.log_dir})")
    conn = ["--connect", endpoint, "--fleet", FLEET, "--scenario", str(floor), *net]
    edge = ["edge", *conn, "--planner", spec.planner, "--seed", str(spec.seed)]
    if spec.loop_priority > 1:  # the edge's loop next, below the robots' (each robot has its own computer)
        edge += ["--loop-priority", str(spec.loop_priority - 1)]
    if not spec.resolution:
        edge.append("--no-deadlock-resolution")
    children.start("edge", [*edge, "--metrics-json", str(children.log_dir / "edge-metrics.json")])
    groups = robot_groups(scenario, spec.robots, spec.processes)
    for k, group in enumerate(groups):
        tuning = ["--others-from", spec.others_from]
        if spec.loop_priority:  # the processes' loops take turns: k starts its rounds k/K into each period
            tuning += ["--loop-priority", str(spec.loop_priority), "--loop-phase", f"{k / len(groups):.4f}"]
        children.start(f"robot-{k}", ["robot", *conn, *group, *tuning])
    return endpoint


def _poll(monitor: Any, watch: ThroughputWatch, children: Children) -> None:
    failed = children.failed()
    if failed:
        raise RuntimeError(f"{', '.join(failed)} exited during the run (logs: {children.log_dir})")
    monitor.poll()
    watch.sample(time.time_ns())


def _wait_seen(monitor: Any, watch: ThroughputWatch, children: Children, n: int) -> None:
    deadline = time.monotonic() + STARTUP_S
    seen = 0
    while time.monotonic() < deadline:
        _poll(monitor, watch, children)
        seen = sum(1 for r in watch.robots.values() if r.pose is not None and r.status is not None)
        if seen >= n:
            return
        time.sleep(POLL_S)
    raise RuntimeError(f"only {seen}/{n} robots seen (pose and status) after {STARTUP_S:.0f} s")


# ---- the row ------------------------------------------------------------------------------------------
def _row(
    spec: RunSpec, scenario: Scenario, watch: ThroughputWatch, metrics: dict[str, Any], elapsed_s: float
) -> dict[str, Any]:
    s = watch.summary()
    ratios = free_flow_ratios(scenario, watch.tasks, spec)
    hours = spec.robots * elapsed_s / 3600.0
    stats = edge_stats(metrics)
    return {
        "scenario": scenario.name,
        "pallets": spec.pallets,
        "robots": spec.robots,
        "planner": spec.planner,
        "coordination": coordination(spec),
        "deadlock_resolution": spec.resolution,
        "duration_s": round(elapsed_s, 1),
        "tasks_per_robot_hour": s["tasks"] / hours if hours > 0 else None,
        "free_flow_ratio": float(np.median(ratios)) if ratios else None,
        "free_flow_ratio_p90": float(np.percentile(ratios, 90)) if ratios else None,
        "free_flow_tasks": len(ratios),
        **s,
        **stats,
        "spec": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(spec).items()},
    }


def coordination(spec: RunSpec) -> str:
    """The run's label in the A/B: its planner, marked when the edge did not resolve deadlocks."""
    return spec.planner if spec.resolution else f"{spec.planner} (no resolution)"


def free_flow_ratios(scenario: Scenario, tasks: list[Task], spec: RunSpec) -> list[float]:
    """Each finished task's time ÷ its free-flow time (the module docstring), round the hidden pallets
    too; tasks whose free-flow path the exact planner cannot find (a start inside an inflated obstacle)
    are left out."""
    from edge_server.planning import PlanningWorld, PlanProblem, make_planner

    planner = make_planner("visibility")
    worlds: dict[float, PlanningWorld] = {}
    radii = {r.robot_id: r.radius_m for r in scenario.robots}
    out = []
    for t in tasks:
        if t.goal_xy is None or t.duration_s is None or t.duration_s <= 0:
            continue
        radius = radii.get(t.robot_id, DEFAULT_ROBOT_RADIUS_M)
        world = worlds.setdefault(
            radius,
            PlanningWorld(scenario.grid, robot_radius_m=radius, extra_obstacles=scenario.hidden_obstacles),
        )
        (res,) = planner.plan(world, [PlanProblem(t.start_xy, t.goal_xy)])
        if not res.ok:
            continue
        free_s = res.length_m / spec.cruise_speed_mps
        free_s += turn_angles_rad(t.start_heading_rad, res.waypoints) / spec.turn_rate_radps
        if free_s > 0:
            out.append(t.duration_s / free_s)
    return out


__all__ = ["RunSpec", "free_flow_ratios", "run", "run_one"]
