"""fleet.md and fleet.png of `edgefleet bench fleet` (benchmarks.fleet): one row per fleet size, the
figures' definitions, and four plots against the number of robots."""

from __future__ import annotations

from pathlib import Path
from typing import Any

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


__all__ = ["COLUMNS", "markdown", "plot"]
