"""`edgefleet bench fleet`: the fleet load test (issue 7). For each fleet size N it runs a Zenoh router,
the edge server (with tasks, so planning runs; its CPU and RSS include its planner worker process) and
the N robots in `--processes K` robot processes (default: one per CPU, at most N; each `edgefleet robot
--id ...` with its share of r1..rN, the seeds and the start cells `--count N` would give them) as real
processes on 127.0.0.1, and measures at the edge: pose loss, pose age p50/p99, planning batches per
second and plan time (the edge's metrics), edge CPU and peak RSS (/proc), the robot processes' CPU and
whether their control loops kept their rate (their logs), and the machine's load average. Writes
`fleet.json`, `fleet.md` and `fleet.png` to `--out`.

Pose loss counts, per robot, the poses the edge received against the poses the robot published: each
robot process logs, as it stops, how many poses each of its robots sent (their seqs count from 1 without
gaps). The edge is running before the robots start and stops after them, so it had the chance to
receive every one. The benchmark's own subscriber watches every tenth robot (`PoseWatch`): where a
watched robot's poses went missing, and how a pose's age splits at the router.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from benchmarks.cli import LOOP_PRIORITY, NET_PRIORITY
from benchmarks.fleet_logs import published_counts
from benchmarks.fleet_report import COLUMNS, markdown, plot
from benchmarks.fleet_row import Window, row
from benchmarks.fleet_watch import PoseWatch
from benchmarks.hostprobe import WakeProbe
from edge_server.metric_stats import counts_between
from edgefleet.procs import Children, free_port
from shared.flags import ROBOT_NICE
from shared.keys import Keys
from shared.procstat import cpu_s, tree_cpu_delta_s, tree_cpu_s, tree_rss_bytes
from shared.transport import (
    ConnectionConfig,
    ZenohTransport,
    loop_priority_problem,
    open_transport,
    prompt_callbacks,
)

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = ROOT / "scenarios" / "warehouse-large.toml"
FLEET = "demo"
STARTUP_S = 120.0
WATCH_EVERY = 10  # the benchmark's own subscriber watches r1, r11, r21, ...


# ---- one fleet size -------------------------------------------------------------------------------------
def _metrics(transport: ZenohTransport, keys: Keys) -> dict[str, Any] | None:
    for reply in transport.query(keys.metrics(), timeout_s=2.0):
        snap = msgpack.unpackb(reply.payload, raw=False, strict_map_key=False)
        if isinstance(snap, dict) and "fleet" in snap:
            return snap
    return None


def _wait(cond: Any, timeout_s: float, what: str, children: Children) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        failed = children.failed()
        if failed:
            raise RuntimeError(
                f"{', '.join(failed)} exited while waiting for {what} (logs: {children.log_dir})"
            )
        value = cond()
        if value:
            return value
        time.sleep(0.3)
    raise RuntimeError(f"timed out after {timeout_s:.0f} s waiting for {what} (logs: {children.log_dir})")


def _progress(n: int, elapsed_s: float, total_s: float, quiet: bool) -> None:
    if quiet:
        return
    width = 40
    done = min(1.0, elapsed_s / total_s)
    bar = "#" * int(done * width)
    sys.stderr.write(f"\r  N={n:<4d} [{bar:<{width}}] {elapsed_s:5.0f}/{total_s:.0f} s")
    sys.stderr.flush()


def fleet_ids(scenario: Any, n: int) -> list[str]:
    """r1..rN as `edgefleet robot --count N` names them."""
    from robot_agent.agent_cli import robot_ids

    return robot_ids(scenario, ids=None, count=n)


def watched_robots(scenario: Any, n: int) -> list[str]:
    """The robots PoseWatch subscribes to: every WATCH_EVERY-th of the N, from the first."""
    return fleet_ids(scenario, n)[::WATCH_EVERY]


def robot_groups(scenario: Any, n: int, processes: int) -> list[list[str]]:
    """The `edgefleet robot` arguments of each of `processes` (at most n) robot processes: r1..rN as
    `--count N` names them, split into contiguous near-equal shares, each with the seed its robots would
    have in one `--count N` process (`--seed`: its first robot's index; their start cells follow from
    their ids, robot_agent.fleet.starts_by_id)."""
    ids = fleet_ids(scenario, n)
    k = max(1, min(processes, n))
    bounds = [round(i * n / k) for i in range(k + 1)]
    groups = []
    for a, b in itertools.pairwise(bounds):
        argv = [x for i in ids[a:b] for x in ("--id", i)]
        groups.append([*argv, "--seed", str(a)])
    return groups


@dataclass
class _Fleet:
    """The processes and sessions of one fleet size; `close()` stops whatever was started."""

    children: Children = field(default_factory=Children)
    probe: WakeProbe = field(default_factory=WakeProbe)  # how promptly the loaded host wakes a thread
    transport: ZenohTransport | None = None
    watch: PoseWatch | None = None
    router: subprocess.Popen[bytes] | None = None
    edge: subprocess.Popen[bytes] | None = None
    robots: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def close(self, *, quiet: bool) -> None:
        self.probe.close()
        if self.watch is not None:
            for handle in self.watch.handles:
                handle.close()
        if self.transport is not None:
            self.transport.close()
        self.children.stop()
        if not quiet:
            sys.stderr.write("\n")


def run_one(n: int, args: argparse.Namespace, rate_hz: float, scenario: Any) -> dict[str, Any]:
    """Run router, edge and N robots for `args.duration` seconds; the figures of this fleet size."""
    keys = Keys(FLEET)
    fleet = _Fleet()
    try:
        _start_fleet(fleet, n, args, rate_hz, scenario, keys)
        assert fleet.transport is not None and fleet.watch is not None
        transport = fleet.transport

        def all_alive() -> dict[str, Any] | None:
            snap = _metrics(transport, keys)
            return snap if snap is not None and len(snap["fleet"]["alive"]) >= n else None

        first = _wait(all_alive, STARTUP_S + n, f"{n} robots alive at the edge", fleet.children)
        window = _measure(fleet, n, args, keys, first)
        # robots first, so the edge (still running) takes every pose they published
        children = fleet.children
        robots = fleet.robots
        children.procs = [(name, p) for name, p in children.procs if all(p is not r for r in robots)]
        _stop_robots(robots)
        time.sleep(1.5)
        fleet.watch.close()
        children.stop()
        final = json.loads((children.log_dir / "edge-metrics.json").read_text())
        robot_logs = [
            (children.log_dir / f"robots-{k + 1}.log").read_text(errors="replace") for k in range(len(robots))
        ]
        try:
            published = published_counts(robot_logs, fleet_ids(scenario, n))
        except ValueError as err:
            raise RuntimeError(f"{err} (logs: {children.log_dir})") from err
        return {"robots": n, **row(window, final, published, robot_logs, fleet.watch, children)}
    finally:
        fleet.close(quiet=args.quiet)


def _start_fleet(
    fleet: _Fleet, n: int, args: argparse.Namespace, rate_hz: float, scenario: Any, keys: Keys
) -> None:
    """Router, edge (once it serves metrics: this benchmark's own pose subscriber) and the robot
    processes, each of its share of the N robots and its phase of the control period."""
    children = fleet.children
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ready = children.log_dir / "router.ready"
    net = ["--net-priority", str(args.net_priority)] if args.net_priority else []
    fleet.router = children.start(
        "router", ["router", "--listen", endpoint, "--ready-file", str(ready), *net]
    )
    _wait(ready.exists, STARTUP_S, "the router", children)
    metrics_json = children.log_dir / "edge-metrics.json"
    fleet.edge = children.start(
        "edge",
        [
            "edge",
            "--scenario",
            str(args.scenario),
            "--connect",
            endpoint,
            "--metrics-json",
            str(metrics_json),
            "--planner-nice",
            str(args.planner_nice),
            *net,
        ],
    )
    transport = fleet.transport = open_transport(ConnectionConfig(mode="client", connect=(endpoint,)))
    _wait(lambda: _metrics(transport, keys), STARTUP_S, "the edge's metrics", children)
    fleet.watch = PoseWatch(transport, keys, watched_robots(scenario, n))
    common = ["--scenario", str(args.scenario), "--connect", endpoint]
    common += ["--pose-rate-hz", str(args.pose_rate_hz), "--rate-hz", str(rate_hz)]
    common += ["--others-from", args.others_from, "--sensor-beams", str(args.sensor_beams)]
    common += net
    if args.loop_priority:
        common += ["--loop-priority", str(args.loop_priority)]
    groups = robot_groups(scenario, n, args.processes or os.cpu_count() or 1)
    # the processes' control loops take turns: process k starts its rounds k/K of a period into each
    phases = [
        ["--loop-phase", f"{k / len(groups):.4f}"] if len(groups) > 1 else [] for k in range(len(groups))
    ]
    fleet.robots = [
        children.start(f"robots-{k + 1}", ["robot", *group, *common, *phases[k]], nice=args.robot_nice)
        for k, group in enumerate(groups)
    ]


def _measure(fleet: _Fleet, n: int, args: argparse.Namespace, keys: Keys, first: dict[str, Any]) -> Window:
    """`args.duration` seconds of the running fleet: CPU per process, the edge's peak RSS, its pose
    ages (polled every 2 s and over the window), planning batches, the machine's load meanwhile."""
    transport, watch, edge, router = fleet.transport, fleet.watch, fleet.edge, fleet.router
    assert transport is not None and watch is not None and edge is not None and router is not None
    robots = fleet.robots
    t0 = time.monotonic()
    load0 = os.getloadavg()[0]
    edge_cpu0, robot_cpu0 = tree_cpu_s(edge.pid), [cpu_s(p.pid) for p in robots]
    own_cpu0 = time.process_time()  # this benchmark's own pose subscriber and polls
    router_cpu0 = cpu_s(router.pid)
    batches0 = first["plan_batch"]["count"]
    ages0, wake0 = watch.snapshot(), fleet.probe.snapshot()
    peak_rss, p99s = _poll_window(fleet, n, args, keys, t0)
    _progress(n, args.duration, args.duration, args.quiet)
    window_s = time.monotonic() - t0
    edge_cpu1 = tree_cpu_s(edge.pid)  # the edge with its planner worker
    edge_cpu = tree_cpu_delta_s(edge_cpu0, edge_cpu1) / window_s
    router_cpu = (cpu_s(router.pid) - router_cpu0) / window_s
    own_cpu = (time.process_time() - own_cpu0) / window_s
    robot_cpus = [(cpu_s(p.pid) - c0) / window_s for p, c0 in zip(robots, robot_cpu0, strict=True)]
    load1 = os.getloadavg()[0]
    last = _metrics(transport, keys) or first
    # every pose the edge took in the window: the difference of its pose-age histogram's counts
    ages = counts_between(first["pose_age_hist"]["counts"], last["pose_age_hist"]["counts"])
    watch_ages, host = watch.age_report(ages0), fleet.probe.report(wake0)
    return Window(
        window_s=window_s,
        edge_cpu=edge_cpu,
        router_cpu=router_cpu,
        own_cpu=own_cpu,
        robot_cpus=robot_cpus,
        load_avg=(load0 + load1) / 2,
        batches=last["plan_batch"]["count"] - batches0,
        ages=ages,
        bin_s=last["pose_age_hist"]["bin_s"],
        watch_ages=watch_ages,
        host=host,
        peak_rss=max(peak_rss, tree_rss_bytes(edge.pid, "VmHWM")),
        p99s=p99s,
    )


def _poll_window(
    fleet: _Fleet, n: int, args: argparse.Namespace, keys: Keys, t0: float
) -> tuple[int, list[float]]:
    """Watch the fleet until `args.duration` seconds from `t0` passed: the edge's peak RSS, and its pose
    age p99 every 2 s. Raises RuntimeError if a process exits."""
    assert fleet.transport is not None and fleet.edge is not None
    transport, edge = fleet.transport, fleet.edge
    p99s: list[float] = []  # of the newest 2048 poses at each poll (about 2 s of a 100-robot fleet)
    peak_rss = 0
    next_poll = t0
    while (elapsed := time.monotonic() - t0) < args.duration:
        peak_rss = max(peak_rss, tree_rss_bytes(edge.pid))
        if time.monotonic() >= next_poll:
            snap = _metrics(transport, keys)
            if snap is not None and snap["pose_age_s"]["p99"] is not None:
                p99s.append(snap["pose_age_s"]["p99"])
            next_poll += 2.0
        if fleet.children.failed():
            raise RuntimeError(
                f"{', '.join(fleet.children.failed())} exited (logs: {fleet.children.log_dir})"
            )
        _progress(n, elapsed, args.duration, args.quiet)
        time.sleep(0.5)
    return peak_rss, p99s


def _stop_robots(procs: list[Any]) -> None:
    some = Children()
    some.procs = [(f"robots-{k + 1}", p) for k, p in enumerate(procs)]
    some.stop(grace_s=20.0)


def run(args: argparse.Namespace) -> int:
    import platform

    from shared.maps.scenario import load_scenario

    sizes: list[int] = args.robots
    rate_hz = args.rate_hz or args.pose_rate_hz
    if args.processes is not None and args.processes < 1:
        log.error("--processes must be at least 1, got %d", args.processes)
        return 2
    problem = loop_priority_problem(args.loop_priority, args.net_priority)
    if problem:
        log.error("%s", problem)
        return 2
    scenario = load_scenario(args.scenario)
    args.out.mkdir(parents=True, exist_ok=True)
    prompt_callbacks()  # this process's pose subscriber stamps receipts as promptly as the edge's
    rows = []
    for n in sizes:
        if not args.quiet:
            sys.stderr.write(f"fleet of {n} robots ({args.duration:g} s)\n")
        try:
            rows.append(run_one(n, args, rate_hz, scenario))
        except RuntimeError as err:
            log.error("N=%d: %s", n, err)
            rows.append({"robots": n, "error": str(err)})
    config = {
        "command": "edgefleet bench fleet --robots "
        + ",".join(map(str, sizes))
        + f" --duration {args.duration:g} --pose-rate-hz {args.pose_rate_hz:g}"
        + f" --others-from {args.others_from} --sensor-beams {args.sensor_beams}"
        + ("" if args.processes is None else f" --processes {args.processes}")
        + ("" if args.robot_nice == ROBOT_NICE else f" --robot-nice {args.robot_nice}")
        + ("" if args.planner_nice == 10 else f" --planner-nice {args.planner_nice}")
        + ("" if args.net_priority == NET_PRIORITY else f" --net-priority {args.net_priority}")
        + ("" if args.loop_priority == LOOP_PRIORITY else f" --loop-priority {args.loop_priority}"),
        "host": f"{platform.node() or 'this machine'} ({os.cpu_count()} CPUs)",
        "processes": f"--processes {args.processes}"
        if args.processes is not None
        else f"min(N, {os.cpu_count()} CPUs)",
        "rate_hz": rate_hz,
        "pose_rate_hz": args.pose_rate_hz,
        "others_from": args.others_from,
        "sensor_beams": args.sensor_beams,
        "robot_nice": args.robot_nice,
        "net_priority": args.net_priority,
        "loop_priority": args.loop_priority,
        "duration_s": args.duration,
        "scenario": Path(args.scenario).name,
    }
    (args.out / "fleet.json").write_text(json.dumps({"config": config, "rows": rows}, indent=2) + "\n")
    ok = [r for r in rows if "error" not in r]
    (args.out / "fleet.md").write_text(markdown(ok, config))
    if ok:
        plot(ok, args.out / "fleet.png")
    print(markdown(ok, config))
    return 0 if len(ok) == len(rows) else 1


__all__ = [
    "COLUMNS",
    "WATCH_EVERY",
    "markdown",
    "plot",
    "published_counts",
    "robot_groups",
    "run",
    "run_one",
    "watched_robots",
]
