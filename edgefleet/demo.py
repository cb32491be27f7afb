"""`edgefleet demo`: the local multi-robot demo. Starts a Zenoh router, the edge server and N robot agents
as separate processes on 127.0.0.1, watches the fleet from its own Zenoh session (progress, ground-truth
robot-robot contacts from the robots' published true poses), then stops everything and prints a summary.

Every child is started in its own process group and stopped with SIGINT, then SIGKILL after a grace
period, also when the demo itself is interrupted: no process is left behind.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "warehouse-small.toml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=4, help="number of robot agents (default 4)")
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    p.add_argument("--duration", "--duration-s", dest="duration_s", type=float, default=60.0, help="seconds")
    p.add_argument("--fleet", default="demo")
    p.add_argument("--port", type=int, default=0, help="router port on 127.0.0.1 (0: a free one)")
    p.add_argument("--rerun", nargs="+", metavar=("MODE", "FILE"), help="spawn | serve | save FILE")
    p.add_argument("--json-summary", type=Path, help="write the summary as JSON here")
    p.add_argument("--pose-rate-hz", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--robots-per-process", type=int, default=1, help="agents per robot process (--count)")
    p.add_argument("--quiet", action="store_true", help="no live progress lines")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Children:
    """The demo's processes, stopped in reverse start order."""

    procs: list[tuple[str, subprocess.Popen[bytes]]] = field(default_factory=list)
    log_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="edgefleet-demo-")))

    def start(self, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed by the child's exit
        env = {**os.environ, "RERUN_ANALYTICS": "0", "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(
            [sys.executable, "-m", "edgefleet", *argv],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: a terminal Ctrl-C reaches only the demo
            env=env,
        )
        out.close()
        self.procs.append((name, proc))
        log.debug("started %s (pid %d): %s", name, proc.pid, " ".join(argv))
        return proc

    def failed(self) -> list[str]:
        return [f"{n} (exit {p.returncode})" for n, p in self.procs if p.poll() is not None and p.returncode]

    def stop(self, grace_s: float = 8.0) -> dict[str, int | None]:
        for _, p in reversed(self.procs):
            if p.poll() is None:
                _signal(p, signal.SIGINT)
        deadline = time.monotonic() + grace_s
        codes: dict[str, int | None] = {}
        for name, p in reversed(self.procs):
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on SIGINT; killing it", name)
                _signal(p, signal.SIGKILL)
                p.wait(timeout=5)
            codes[name] = p.returncode
        return codes


def _signal(p: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, sig)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _wait_for_port(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


def run(args: argparse.Namespace) -> int:
    from edgefleet.monitor import FleetMonitor
    from shared.maps import MapFormatError
    from shared.maps.scenario import load_scenario
    from shared.transport import ConnectionConfig, init_logging, open_transport

    try:
        scenario = load_scenario(args.scenario)
    except (OSError, MapFormatError) as err:
        log.error("cannot load scenario: %s", err)
        return 2
    if args.robots < 1:
        log.error("--robots must be >= 1, got %d", args.robots)
        return 2
    port = args.port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ids = [r.robot_id for r in scenario.robots][: args.robots]
    extra = (f"r{i}" for i in itertools.count(1) if f"r{i}" not in ids)
    ids += list(itertools.islice(extra, args.robots - len(ids)))
    conn = ["--connect", endpoint]
    children = Children()
    interrupted = False
    previous = signal.signal(signal.SIGTERM, _interrupt)
    init_logging()
    transport = None
    summary: dict[str, Any] = {}
    try:
        children.start("router", ["router", "--listen", endpoint])
        if not _wait_for_port(port, 15):
            log.error("the router did not start listening on %s (log: %s)", endpoint, children.log_dir)
            return 1
        edge_argv = [
            "edge",
            "--scenario",
            str(args.scenario),
            "--fleet",
            args.fleet,
            "--seed",
            str(args.seed),
            *conn,
        ]
        metrics_file = children.log_dir / "edge-metrics.json"
        edge_argv += ["--metrics-json", str(metrics_file)]
        if args.rerun:
            edge_argv += ["--rerun", *args.rerun]
        children.start("edge", edge_argv)
        per = max(1, args.robots_per_process)
        for k in range(0, len(ids), per):
            group = ids[k : k + per]
            argv = ["robot", "--scenario", str(args.scenario), "--fleet", args.fleet, *conn]
            argv += ["--pose-rate-hz", str(args.pose_rate_hz), "--seed", str(args.seed + k)]
            for rid in group:
                argv += ["--id", rid]
            children.start("robot-" + "-".join(group), argv)
        transport = open_transport(ConnectionConfig(mode="client", connect=(endpoint,)))
        monitor = FleetMonitor(transport, args.fleet, scenario, ids)
        log.info(
            "demo: %d robots on %s for %.0f s (router %s, logs in %s)",
            len(ids),
            scenario.name,
            args.duration_s,
            endpoint,
            children.log_dir,
        )
        t0 = time.monotonic()
        next_line = t0 + 5.0
        while (elapsed := time.monotonic() - t0) < args.duration_s:
            monitor.poll()
            dead = children.failed()
            if dead:
                log.error("a process exited early: %s (logs in %s)", ", ".join(dead), children.log_dir)
                break
            if not args.quiet and time.monotonic() >= next_line:
                next_line += 5.0
                print(f"[{elapsed:5.1f} s] {monitor.progress_line()}", flush=True)
            time.sleep(0.05)
        monitor.poll()
        summary = monitor.summary(duration_s=min(time.monotonic() - t0, args.duration_s))
        summary["edge_metrics"] = monitor.query_metrics()
    except KeyboardInterrupt:
        interrupted = True
        log.warning("interrupted: stopping the demo")
    finally:
        if transport is not None:
            transport.close()
        codes = children.stop()
        signal.signal(signal.SIGTERM, previous)
    summary["exit_codes"] = codes
    if summary.get("robots") is not None:
        metrics_file = children.log_dir / "edge-metrics.json"
        if metrics_file.exists():
            summary["edge_metrics"] = json.loads(metrics_file.read_text()) or summary.get("edge_metrics")
        _add_edge_figures(summary)
        print(format_summary(summary))
        if args.json_summary:
            args.json_summary.write_text(json.dumps(summary, indent=2, default=_jsonable))
    if interrupted:
        return 130
    return 0 if all(c in (0, None) for c in codes.values()) and summary.get("robots") is not None else 1


def _add_edge_figures(summary: dict[str, Any]) -> None:
    """Copy the latency percentiles the summary reports out of the edge's metrics snapshot."""
    m = summary.get("edge_metrics") or {}
    robot_side = (m.get("sighting_to_route_s") or {}).get("robot") or {}
    pose_age = m.get("pose_age_s") or {}
    for name, stats in (("sighting_to_route", robot_side), ("pose_age", pose_age)):
        for p in ("p50", "p99"):
            summary[f"{name}_{p}_s"] = stats.get(p)
    summary["sighting_to_route_count"] = robot_side.get("count", 0)
    summary["rejected_total"] = m.get("rejected_total")


def _jsonable(v: object) -> object:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return str(v)


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"demo summary: {s['robots']} robots, {s['duration_s']:.1f} s",
        f"  goals reached          {s['goals_reached']}",
        f"  collisions             obstacle {s['collisions_obstacle']}, robot-robot {s['collisions_robot']}",
        f"  distance driven        {s['distance_m']:.1f} m",
        f"  max lateral deviation  {100 * s['max_lateral_dev_m']:.1f} cm (while tracking a route)",
        "  sighting -> route      " + _p50_p99(s, "sighting_to_route"),
        "  pose age at the edge   " + _p50_p99(s, "pose_age"),
    ]
    for rid, t in sorted(s.get("traffic", {}).items()):
        lines.append(
            f"  traffic {rid:<6}         {t['msgs_per_s']:.1f} msg/s, {t['bytes_per_s'] / 1000:.2f} kB/s"
        )
    return "\n".join(lines)


def _p50_p99(s: dict[str, Any], name: str) -> str:
    return f"p50 {_ms(s.get(name + '_p50_s'))}, p99 {_ms(s.get(name + '_p99_s'))}"


def _ms(v: float | None) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{1000 * v:.1f} ms"
