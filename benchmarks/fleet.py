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
import re
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgpack

from benchmarks.cli import LOOP_PRIORITY, NET_PRIORITY
from benchmarks.hostprobe import WakeProbe
from edge_server.metrics import Histogram, counts_between
from edgefleet.procs import Children, free_port
from shared.codec import DecodeError, decode
from shared.flags import ROBOT_NICE
from shared.keys import Keys
from shared.messages import Pose
from shared.procstat import cpu_s, loop_overruns, loop_summary, tree_cpu_delta_s, tree_cpu_s, tree_rss_bytes
from shared.transport import (
    ConnectionConfig,
    Inbox,
    Received,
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
_TICKS_RE = re.compile(r"stopping (\d+) robot\(s\) after (\d+) ticks")
_PUBLISHED_RE = re.compile(r" ([A-Za-z0-9_-]+): published (\d+) poses$", re.M)
WATCH_EVERY = 10  # the benchmark's own subscriber watches r1, r11, r21, ...


# ---- one fleet size -------------------------------------------------------------------------------------
class PoseWatch:
    """This benchmark's own subscriber to the poses of a sample of the robots (`robot_ids`; every tenth:
    decoding every pose here would take CPU from the processes it measures), drained by a thread: how
    many poses of each arrived here. A lost pose of a watched robot that arrived
    here and not at the edge was lost between the router and the edge; one that arrived at neither,
    before the router.

    It also times the poses, one host clock for all: their age here (receipt − stamp), and that age
    split at the router by the timestamp the router gives each sample (robot → router, router → here).
    This process runs at normal priority with little else to do, so its receipts show what any
    ordinary subscriber would see; a tail the edge shows and this subscriber does not is the edge's own.
    """

    def __init__(self, transport: ZenohTransport, keys: Keys, robot_ids: list[str]) -> None:
        self.inbox: Inbox[Received] = Inbox(maxlen=500_000)
        self.robot_ids = list(robot_ids)
        self.seen: dict[str, int] = {}
        self.ages = {part: Histogram() for part in _AGE_PARTS}
        self._lock = threading.Lock()  # drain() runs on the thread and on the caller's
        self.handles = [
            transport.subscribe(keys.pose(rid), self.inbox, router_stamps=True) for rid in self.robot_ids
        ]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pose-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self.drain()

    def drain(self) -> None:
        with self._lock:
            self._take(self.inbox.drain())

    def _take(self, samples: list[Received]) -> None:
        for sample in samples:
            try:
                pose = decode(sample.payload, expected=Pose)
            except DecodeError:
                continue
            self.seen[pose.robot_id] = self.seen.get(pose.robot_id, 0) + 1
            self.ages["here"].add((sample.received_ns - pose.stamp_ns) / 1e9)
            if sample.routed_ns is not None:
                self.ages["to_router"].add((sample.routed_ns - pose.stamp_ns) / 1e9)
                self.ages["from_router"].add((sample.received_ns - sample.routed_ns) / 1e9)

    def snapshot(self) -> dict[str, list[list[int]]]:
        """The age histograms' counts now: a mark to measure a window from (`age_report`)."""
        self.drain()
        with self._lock:
            return {part: h.counts() for part, h in self.ages.items()}

    def age_report(self, mark: dict[str, list[list[int]]]) -> dict[str, float | None]:
        """p50 and p99 (ms) of each age part over the poses taken since `mark`."""
        now = self.snapshot()
        out: dict[str, float | None] = {}
        for part in _AGE_PARTS:
            counts = counts_between(mark[part], now[part])
            for p in (50, 99):
                out[f"watch_age_{part}_p{p}_ms"] = _ms(
                    Histogram.percentile_of(counts, p, self.ages[part].bin_s)
                )
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for handle in self.handles:
            handle.close()
        self.drain()


_AGE_PARTS = ("here", "to_router", "from_router")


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


def published_counts(robot_logs: list[str], ids: list[str]) -> dict[str, int]:
    """Each robot's count of the poses it published, from its process's closing log lines; ValueError
    naming the robots of `ids` that logged none (a process that did not stop cleanly): without it their
    loss cannot be counted."""
    counts = {rid: int(n) for text in robot_logs for rid, n in _PUBLISHED_RE.findall(text)}
    missing = [rid for rid in ids if rid not in counts]
    if missing:
        shown = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
        raise ValueError(f"{len(missing)} robot(s) logged no pose count as they stopped ({shown})")
    return {rid: counts[rid] for rid in ids}


def watched_robots(scenario: Any, n: int) -> list[str]:
    """The robots PoseWatch subscribes to: every WATCH_EVERY-th of the N, from the first."""
    return fleet_ids(scenario, n)[::WATCH_EVERY]


def robot_groups(scenario: Any, n: int, processes: int) -> list[list[str]]:
    """The `edgefleet robot` arguments of each of `processes` (at most n) robot processes: r1..rN as
    `--count N` names them, split into contiguous near-equal shares, each with the seed and start cells
    its robots would have in one `--count N` process (`--seed`: its first robot's index; `--spawn-offset`:
    the robots the scenario does not list in the earlier shares)."""
    ids = fleet_ids(scenario, n)
    listed = {r.robot_id for r in scenario.robots}
    k = max(1, min(processes, n))
    bounds = [round(i * n / k) for i in range(k + 1)]
    groups = []
    for a, b in itertools.pairwise(bounds):
        offset = sum(1 for i in ids[:a] if i not in listed)
        argv = [x for i in ids[a:b] for x in ("--id", i)]
        groups.append([*argv, "--seed", str(a), "--spawn-offset", str(offset)])
    return groups


def run_one(n: int, args: argparse.Namespace, rate_hz: float, scenario: Any) -> dict[str, Any]:
    """Run router, edge and N robots for `args.duration` seconds; the figures of this fleet size."""
    keys = Keys(FLEET)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    children = Children()
    metrics_json = children.log_dir / "edge-metrics.json"
    transport: ZenohTransport | None = None
    watch: PoseWatch | None = None
    probe = WakeProbe()  # how promptly the loaded host wakes a sleeping thread
    row: dict[str, Any] = {"robots": n}
    try:
        ready = children.log_dir / "router.ready"
        net = ["--net-priority", str(args.net_priority)] if args.net_priority else []
        router = children.start("router", ["router", "--listen", endpoint, "--ready-file", str(ready), *net])
        _wait(ready.exists, STARTUP_S, "the router", children)
        edge = children.start(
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
        transport = open_transport(ConnectionConfig(mode="client", connect=(endpoint,)))
        _wait(lambda: _metrics(transport, keys), STARTUP_S, "the edge's metrics", children)
        watch = PoseWatch(transport, keys, watched_robots(scenario, n))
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
        robots = [
            children.start(f"robots-{k + 1}", ["robot", *group, *common, *phases[k]], nice=args.robot_nice)
            for k, group in enumerate(groups)
        ]

        def all_alive() -> dict[str, Any] | None:
            snap = _metrics(transport, keys)
            return snap if snap is not None and len(snap["fleet"]["alive"]) >= n else None

        first = _wait(all_alive, STARTUP_S + n, f"{n} robots alive at the edge", children)
        t0 = time.monotonic()
        load0 = os.getloadavg()[0]
        edge_cpu0, robot_cpu0 = tree_cpu_s(edge.pid), [cpu_s(p.pid) for p in robots]
        own_cpu0 = time.process_time()  # this benchmark's own pose subscriber and polls
        router_cpu0 = cpu_s(router.pid)
        batches0 = first["plan_batch"]["count"]
        ages0, wake0 = watch.snapshot(), probe.snapshot()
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
            if children.failed():
                raise RuntimeError(f"{', '.join(children.failed())} exited (logs: {children.log_dir})")
            _progress(n, elapsed, args.duration, args.quiet)
            time.sleep(0.5)
        _progress(n, args.duration, args.duration, args.quiet)
        window_s = time.monotonic() - t0
        edge_cpu1 = tree_cpu_s(edge.pid)  # the edge with its planner worker
        edge_cpu = tree_cpu_delta_s(edge_cpu0, edge_cpu1) / window_s
        router_cpu = (cpu_s(router.pid) - router_cpu0) / window_s
        own_cpu = (time.process_time() - own_cpu0) / window_s
        robot_cpus = [(cpu_s(p.pid) - c0) / window_s for p, c0 in zip(robots, robot_cpu0, strict=True)]
        load1 = os.getloadavg()[0]
        last = _metrics(transport, keys) or first
        batches = last["plan_batch"]["count"] - batches0
        # every pose the edge took in the window: the difference of its pose-age histogram's counts
        ages = counts_between(first["pose_age_hist"]["counts"], last["pose_age_hist"]["counts"])
        bin_s = last["pose_age_hist"]["bin_s"]
        watch_ages, host = watch.age_report(ages0), probe.report(wake0)
        peak_rss = max(peak_rss, tree_rss_bytes(edge.pid, "VmHWM"))
        # robots first, so the edge (still running) takes every pose they published
        children.procs = [(name, p) for name, p in children.procs if all(p is not r for r in robots)]
        _stop_robots(robots)
        time.sleep(1.5)
        watch.close()
        children.stop()
        final = json.loads(metrics_json.read_text())
        received = {
            rid: entry["traffic"].get("pose", {}).get("messages", 0) for rid, entry in final["robots"].items()
        }
        robot_logs = [
            (children.log_dir / f"robots-{k + 1}.log").read_text(errors="replace") for k in range(len(robots))
        ]
        try:
            published = published_counts(robot_logs, fleet_ids(scenario, n))
        except ValueError as err:
            raise RuntimeError(f"{err} (logs: {children.log_dir})") from err
        lost = {rid: max(0, seq - received.get(rid, 0)) for rid, seq in published.items()}
        overruns = [loop_overruns(t) for t in robot_logs]
        rates = [_tick_rate_hz(t) for t in robot_logs]
        pose_rates = [_pose_rate_hz(t) for t in robot_logs]
        summaries = [s for s in (loop_summary(t) for t in robot_logs) if s is not None]
        row.update(
            {
                "duration_s": round(window_s, 1),
                "poses_published": sum(published.values()),
                "poses_received": sum(min(received.get(r, 0), s) for r, s in published.items()),
                "pose_loss": sum(lost.values()) / max(1, sum(published.values())),
                "robots_with_loss": sum(1 for v in lost.values() if v),
                # where the lost ones went missing: robot -> [published, seen by this benchmark (None:
                # not one it watched), at the edge]
                "pose_loss_by_robot": {
                    rid: [
                        seq,
                        watch.seen.get(rid, 0) if rid in watch.robot_ids else None,
                        received.get(rid, 0),
                    ]
                    for rid, seq in sorted(published.items())
                    if lost[rid]
                },
                "poses_aged": sum(n for _, n in ages),
                "pose_age_p50_ms": _ms(Histogram.percentile_of(ages, 50, bin_s)),
                "pose_age_p99_ms": _ms(Histogram.percentile_of(ages, 99, bin_s)),
                "pose_age_p999_ms": _ms(Histogram.percentile_of(ages, 99.9, bin_s)),
                "pose_age_p99_worst_ms": 1e3 * max(p99s) if p99s else None,
                **watch_ages,
                **host,
                "plan_batches_per_s": batches / window_s,
                "plan_batch_p50": final["plan_batch"]["p50"],
                "plan_time_p50_ms": _ms(final["plan_time_s"]["p50"]),
                "plan_time_p99_ms": _ms(final["plan_time_s"]["p99"]),
                "edge_cpu_cores": edge_cpu,
                "router_cpu_cores": router_cpu,
                "bench_cpu_cores": own_cpu,
                "edge_rss_peak_mib": peak_rss / 2**20,
                "robot_processes": len(robots),
                "robot_cpu_cores": sum(robot_cpus),
                "robot_cpu_cores_per_process": robot_cpus,
                "robot_loop_overruns": sum(overruns),
                "robot_tick_rate_hz": min((r for r in rates if r is not None), default=None),
                "robot_tick_rate_hz_per_process": rates,
                # poses per second of the robot that published the fewest
                "robot_pose_rate_hz": min((r for r in pose_rates if r is not None), default=None),
                # main-thread CPU of one robot's tick, the processes' mean weighted by their rounds
                "robot_tick_cpu_ms": sum(s.tick_cpu_ms * s.rounds for s in summaries)
                / max(1, sum(s.rounds for s in summaries))
                if summaries
                else None,
                "load_avg_1min": (load0 + load1) / 2,
                "rejected_total": final["rejected_total"],
                "logs": str(children.log_dir),
            }
        )
        return row
    finally:
        probe.close()
        if watch is not None:
            for handle in watch.handles:
                handle.close()
        if transport is not None:
            transport.close()
        children.stop()
        if not args.quiet:
            sys.stderr.write("\n")


def _ms(value: float | None) -> float | None:
    return None if value is None else 1e3 * value


def _tick_rate_hz(robot_log: str) -> float | None:
    """Control-loop rounds per second of one robot process, from its log."""
    ticks = _TICKS_RE.search(robot_log)
    run_s = _robot_run_s(robot_log) if ticks is not None else None
    return int(ticks.group(2)) / run_s if ticks is not None and run_s else None


def _pose_rate_hz(robot_log: str) -> float | None:
    """Poses per second of the robot of one process that published the fewest, from its log."""
    counts = [int(n) for _, n in _PUBLISHED_RE.findall(robot_log)]
    run_s = _robot_run_s(robot_log) if counts else None
    return min(counts) / run_s if counts and run_s else None


def _robot_run_s(text: str) -> float | None:
    """Seconds the robot process's control loop ran: from its 'control loop: N robot(s) at' line (before
    that line existed: its last 'started at' line, the last agent made) to its 'stopping' line."""
    stamp = r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3}) "
    starts = re.findall(stamp + r".*control loop: \d+ robot\(s\) at", text, re.M) or re.findall(
        stamp + r".*started at", text, re.M
    )
    stops = re.findall(stamp + r".*stopping \d+ robot", text, re.M)
    if not starts or not stops:
        return None

    def seconds(m: tuple[str, str]) -> float:
        return time.mktime(time.strptime(m[0], "%Y-%m-%d %H:%M:%S")) + int(m[1]) / 1e3

    return seconds(stops[-1]) - seconds(starts[-1])


def _stop_robots(procs: list[Any]) -> None:
    some = Children()
    some.procs = [(f"robots-{k + 1}", p) for k, p in enumerate(procs)]
    some.stop(grace_s=20.0)


# ---- report ---------------------------------------------------------------------------------------------
COLUMNS = [
    ("robots", "robots", "{:d}"),
    ("robot_processes", "robot procs", "{:d}"),
    ("pose_loss", "pose loss", "{:.3%}"),
    ("pose_age_p50_ms", "pose age p50 ms", "{:.1f}"),
    ("pose_age_p99_ms", "pose age p99 ms", "{:.1f}"),
    ("pose_age_p999_ms", "pose age p99.9 ms", "{:.1f}"),
    ("pose_age_p99_worst_ms", "p99 worst 2 s ms", "{:.1f}"),
    ("plan_batches_per_s", "plan batches/s", "{:.2f}"),
    ("plan_time_p50_ms", "plan ms p50", "{:.0f}"),
    ("plan_time_p99_ms", "plan ms p99", "{:.0f}"),
    ("edge_cpu_cores", "edge CPU (cores)", "{:.2f}"),
    ("router_cpu_cores", "router CPU (cores)", "{:.2f}"),
    ("bench_cpu_cores", "bench CPU (cores)", "{:.2f}"),
    ("edge_rss_peak_mib", "edge RSS peak MiB", "{:.0f}"),
    ("robot_cpu_cores", "robots CPU (cores)", "{:.2f}"),
    ("robot_tick_rate_hz", "robot tick Hz", "{:.2f}"),
    ("robot_pose_rate_hz", "robot pose Hz (min)", "{:.2f}"),
    ("robot_tick_cpu_ms", "robot tick CPU ms", "{:.2f}"),
    ("robot_loop_overruns", "loop overruns", "{:d}"),
    ("watch_age_here_p99_ms", "age p99 at own sub ms", "{:.1f}"),
    ("watch_age_to_router_p99_ms", "robot→router p99 ms", "{:.1f}"),
    ("watch_age_from_router_p99_ms", "router→sub p99 ms", "{:.1f}"),
    ("wake_delay_p99_ms", "wake-up delay p99 ms", "{:.1f}"),
    ("wake_stalls_per_min", "stalls ≥30 ms /min", "{:.0f}"),
    ("load_avg_1min", "load avg", "{:.1f}"),
]


def _cell(value: Any, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def markdown(rows: list[dict[str, Any]], config: dict[str, Any]) -> str:
    head = "| " + " | ".join(title for _, title, _ in COLUMNS) + " |"
    rule = "|" + "|".join("---:" for _ in COLUMNS) + "|"
    body = ["| " + " | ".join(_cell(r.get(k), f) for k, _, f in COLUMNS) + " |" for r in rows]
    return "\n".join(
        [
            "# Fleet load test",
            "",
            f"`{config['command']}` on {config['host']}: router, edge (with tasks) and the N robots in "
            f"{config['processes']} robot processes (`edgefleet robot --id ...`, each a share of r1..rN, "
            f"at nice {config.get('robot_nice', 0)}, "
            f"control and pose rate {config['rate_hz']:g} / {config['pose_rate_hz']:g} Hz) on scenario "
            f"`{config['scenario']}`, {config['duration_s']:g} s measured per fleet size after every robot is "
            "alive at the edge. "
            + (
                f"The router's, the edge's and the robots' Zenoh network threads run under SCHED_FIFO "
                f"{config['net_priority']} (`--net-priority`)."
                if config.get("net_priority")
                else "Every thread at normal priority (`--net-priority 0`)."
            )
            + (
                f" The robots' control loops run under SCHED_FIFO {config['loop_priority']} "
                "(`--loop-priority`)."
                if config.get("loop_priority")
                else " The robots' control loops run at normal priority (`--loop-priority 0`)."
            ),
            "",
            head,
            rule,
            *body,
            "",
            "- pose loss: 1 − received / published over all robots; published = each robot's own count, "
            "logged as its process stops (seqs count from 1 without gaps), received = the edge's pose "
            "count per robot.",
            "- pose age: receipt − stamp at the edge (clock-offset corrected), of every pose it took in the "
            "window (its pose-age histogram, 0.5 ms bins, upper edges); 'p99 worst 2 s': the largest p99 "
            "of its newest 2048 poses (about 2 s at 100 robots) over polls every 2 s.",
            "- plan batches/s: planning ticks per second; plan time: per tick (the edge's metrics).",
            "- CPU: utime + stime from /proc/PID/stat over the measured window, in cores (1.0 = one core "
            "busy); RSS peak: VmHWM of the edge process and its planner worker, summed.",
            "- CPU of the robots: all robot processes together; bench CPU: this benchmark's own process "
            "(its pose subscriber, the polls of the edge's metrics), which shares the host too.",
            "- robot tick Hz: control-loop rounds per second of the slowest robot process (its log); robot "
            "pose Hz: poses per second of the robot that published the fewest (its own count); robot "
            "tick CPU: main-thread CPU of one robot's tick (the loops' closing summaries); loop overruns: "
            "rounds that took longer than one period, all processes together.",
            "- age at own sub: the same window's poses of every tenth robot at the benchmark's own pose "
            "subscriber (normal priority, otherwise idle), split at the router by the timestamp the router gives each sample: "
            "robot→router (stamp to router) and router→sub (router to receipt); one host clock.",
            "- wake-up delay: how much later than asked a probe process (one thread, nothing else to do) "
            "that sleeps 5 ms over and over wakes up (a pose's age is a chain of such wake-ups: robot's network thread, "
            "router, receiver); stalls: wake-ups 30 ms or more late, per minute.",
            "- load avg: the machine's 1-minute load average (os.getloadavg) over the measured window, "
            "everything on the machine included: on a shared machine other work competes for the cores.",
            "",
        ]
    )


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["robots"] for r in rows]

    def series(key: str, scale: float = 1.0) -> list[float]:
        return [float("nan") if r.get(key) is None else r[key] * scale for r in rows]

    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    ax = axes[0][0]
    ax.plot(n, series("pose_loss", 100), "o-")
    ax.set_title("pose loss at the edge (%)")
    ax = axes[0][1]
    ax.plot(n, series("pose_age_p50_ms"), "o-", label="p50")
    ax.plot(n, series("pose_age_p99_ms"), "s-", label="p99")
    ax.axhline(100, color="grey", ls="--", lw=0.8, label="target p99")
    ax.set_title("pose age at the edge (ms)")
    ax.legend()
    ax = axes[1][0]
    ax.plot(n, series("edge_cpu_cores"), "o-", label="edge")
    ax.plot(n, series("router_cpu_cores"), "^-", label="router")
    ax.plot(n, series("robot_cpu_cores"), "s-", label="robot process")
    ax.set_title("CPU (cores)")
    ax.legend()
    ax = axes[1][1]
    ax.plot(n, series("edge_rss_peak_mib"), "o-", label="edge RSS peak (MiB)")
    ax2 = ax.twinx()
    ax2.plot(n, series("plan_time_p50_ms"), "s-", color="tab:orange", label="plan time p50 (ms)")
    ax.set_title("edge memory and plan time")
    ax.legend(loc="upper left")
    ax2.legend(loc="lower right")
    for a in axes.flat:
        a.set_xlabel("robots")
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
