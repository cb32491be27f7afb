"""The figures of one fleet size of `edgefleet bench fleet` (a row of fleet.json), from what its measured
window gave (`Window`), the edge's final metrics and the robot processes' logs (benchmarks.fleet)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from benchmarks.fleet_logs import pose_rate_hz, tick_rate_hz
from benchmarks.fleet_watch import PoseWatch, ms
from edge_server.metric_stats import Histogram
from edgefleet.procs import Children
from shared.procstat import loop_overruns, loop_summary


@dataclass(frozen=True)
class Window:
    """What the measured window of one fleet size gave, before the robots stop."""

    window_s: float
    edge_cpu: float
    router_cpu: float
    own_cpu: float
    robot_cpus: list[float]
    load_avg: float
    batches: int
    ages: list[list[int]]  # the pose-age histogram's [bin, count] pairs over the window
    bin_s: float
    watch_ages: dict[str, float | None]
    host: dict[str, Any]
    peak_rss: int
    p99s: list[float]


def row(
    w: Window,
    final: dict[str, Any],
    published: dict[str, int],
    robot_logs: list[str],
    watch: PoseWatch,
    children: Children,
) -> dict[str, Any]:
    """The figures of one fleet size (fleet.json's row, less its "robots")."""
    received = {
        rid: entry["traffic"].get("pose", {}).get("messages", 0) for rid, entry in final["robots"].items()
    }
    return {
        "duration_s": round(w.window_s, 1),
        **_loss(published, received, watch),
        "poses_aged": sum(n for _, n in w.ages),
        "pose_age_p50_ms": ms(Histogram.percentile_of(w.ages, 50, w.bin_s)),
        "pose_age_p99_ms": ms(Histogram.percentile_of(w.ages, 99, w.bin_s)),
        "pose_age_p999_ms": ms(Histogram.percentile_of(w.ages, 99.9, w.bin_s)),
        "pose_age_p99_worst_ms": 1e3 * max(w.p99s) if w.p99s else None,
        **w.watch_ages,
        **w.host,
        "plan_batches_per_s": w.batches / w.window_s,
        "plan_batch_p50": final["plan_batch"]["p50"],
        "plan_time_p50_ms": ms(final["plan_time_s"]["p50"]),
        "plan_time_p99_ms": ms(final["plan_time_s"]["p99"]),
        "edge_cpu_cores": w.edge_cpu,
        "router_cpu_cores": w.router_cpu,
        "bench_cpu_cores": w.own_cpu,
        "edge_rss_peak_mib": w.peak_rss / 2**20,
        **_robot_loops(robot_logs, w.robot_cpus),
        "load_avg_1min": w.load_avg,
        "rejected_total": final["rejected_total"],
        "logs": str(children.log_dir),
    }


def _loss(published: dict[str, int], received: dict[str, int], watch: PoseWatch) -> dict[str, Any]:
    """Pose loss: the poses the robots published against those the edge received, and per robot with a
    loss where its poses went missing."""
    lost = {rid: max(0, seq - received.get(rid, 0)) for rid, seq in published.items()}
    return {
        "poses_published": sum(published.values()),
        "poses_received": sum(min(received.get(r, 0), s) for r, s in published.items()),
        "pose_loss": sum(lost.values()) / max(1, sum(published.values())),
        "robots_with_loss": sum(1 for v in lost.values() if v),
        # where the lost ones went missing: robot -> [published, seen by this benchmark (None: not one it
        # watched), at the edge]
        "pose_loss_by_robot": {
            rid: [
                seq,
                watch.seen.get(rid, 0) if rid in watch.robot_ids else None,
                received.get(rid, 0),
            ]
            for rid, seq in sorted(published.items())
            if lost[rid]
        },
    }


def _robot_loops(robot_logs: list[str], robot_cpus: list[float]) -> dict[str, Any]:
    """The robot processes: their CPU, and whether their control loops kept their rate (their logs)."""
    overruns = [loop_overruns(t) for t in robot_logs]
    rates = [tick_rate_hz(t) for t in robot_logs]
    pose_rates = [pose_rate_hz(t) for t in robot_logs]
    summaries = [s for s in (loop_summary(t) for t in robot_logs) if s is not None]
    return {
        "robot_processes": len(robot_logs),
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
    }


__all__ = ["Window", "row"]
