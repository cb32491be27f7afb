"""`edgefleet demo`: the local multi-robot demo. Starts a Zenoh router, the edge server and N robot agents
as separate processes on 127.0.0.1, watches the fleet from its own Zenoh session (progress, ground-truth
robot-robot contacts from the robots' published true poses), then stops everything and prints a summary.

`--secure` runs it as docker-compose.yml deploys it: the router with deploy/zenoh's mutual-TLS config and
access control (default deny) on tls/127.0.0.1, every program with its own certificate (a temporary CA
from `edgefleet certs`, or `--certs DIR`), robots taking each other's positions from the edge's fleet view.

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
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edgefleet.certs import CLIENT_CN, EDGE_CN, ROUTER_CN, create_pki, identities, router_config_text

log = logging.getLogger(__name__)

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "warehouse-small.toml"
ROBOT_NICE = 5  # the simulated robots' processes yield the shared cores to the router, edge and links
ZENOH_CONFIGS = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
CLIENT_MTLS_CONFIG = ZENOH_CONFIGS / "client-mtls.json5"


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
    p.add_argument(
        "--secure",
        action="store_true",
        help="mutual TLS and access control as in docker-compose.yml (one certificate per program)",
    )
    p.add_argument(
        "--certs",
        type=Path,
        metavar="DIR",
        help="with --secure: the certificates of `edgefleet certs --out DIR` (default: a temporary CA)",
    )


@dataclass(frozen=True)
class Security:
    """The secure demo's credentials: the certificate directory and the router config written for it."""

    certs: Path
    router_config: Path
    temporary: bool

    def flags(self, identity: str) -> list[str]:
        """The connection flags of a program that joins as `identity`."""
        cfg = ["--config", str(CLIENT_MTLS_CONFIG)] if identity != "router" else []
        return [*cfg, "--identity", identity, "--tls-dir", str(self.certs)]

    def client_connection(self, endpoint: str) -> Any:
        """The monitor's ConnectionConfig: the client identity (it reads poses, statuses, metrics)."""
        from shared.transport import ConnectionConfig, security_json5

        extra = security_json5(mode="client", identity=CLIENT_CN, tls_dir=self.certs, password_file=None)
        return ConnectionConfig(
            mode="client", connect=(endpoint,), config_file=CLIENT_MTLS_CONFIG, extra_json5=extra
        )


def prepare_security(certs: Path | None, *, fleet: str, robot_ids: list[str], log_dir: Path) -> Security:
    """Credentials for a secure demo of `robot_ids`, and the router config (its access rules list exactly
    these robots). Raises ValueError when a given `certs` directory lacks one of them."""
    if certs is None:
        tmp = Path(tempfile.mkdtemp(prefix="edgefleet-certs-"))
        create_pki(tmp, robot_ids, fleet=fleet)
        certs, temporary = tmp, True
    else:
        names = [ROUTER_CN, *(i.name for i in identities(robot_ids))]
        missing = [f for n in names for f in (f"{n}.pem", f"{n}.key") if not (certs / f).is_file()]
        if not (certs / "ca.pem").is_file() or missing:
            raise ValueError(
                f"{certs}: missing {', '.join(['ca.pem', *missing][:6])}: run "
                f"`edgefleet certs --out {certs} --robots {','.join(robot_ids)}`"
            )
        temporary = False
    router_config = log_dir / "router-mtls.json5"
    router_config.write_text(router_config_text(fleet, robot_ids, auth="mtls"))
    return Security(certs.resolve(), router_config, temporary)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def add_robot_nice_flag(p: argparse.ArgumentParser) -> None:
    """`--robot-nice 0-19` (default ROBOT_NICE): the tools that run simulated robots beside the edge."""
    p.add_argument(
        "--robot-nice",
        type=int,
        default=ROBOT_NICE,
        choices=range(0, 20),
        metavar="0-19",
        help=f"how much the simulated robots' processes lower their CPU priority (default {ROBOT_NICE}): "
        "on a floor each robot has its own computer, here they share the cores with the router and the "
        "edge they load, and yield them to those first",
    )


@dataclass
class Children:
    """The demo's processes, stopped in reverse start order."""

    procs: list[tuple[str, subprocess.Popen[bytes]]] = field(default_factory=list)
    log_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="edgefleet-demo-")))

    def start(self, name: str, argv: list[str], *, nice: int = 0) -> subprocess.Popen[bytes]:
        """Start `edgefleet ARGV` as `name` (its output in `name`.log); `nice` > 0 lowers its CPU
        priority by that much from its first instruction (`nice -n`)."""
        out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed by the child's exit
        env = {**os.environ, "RERUN_ANALYTICS": "0", "PYTHONUNBUFFERED": "1"}
        prefix = ["nice", "-n", str(nice)] if nice > 0 else []
        proc = subprocess.Popen(
            [*prefix, sys.executable, "-m", "edgefleet", *argv],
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
        """Stop the children in tiers, newest first: all robots together, then each other process in
        reverse start order (the edge before the router), each tier with SIGINT, then SIGKILL after
        `grace_s`. A router that goes at the same time as its clients can leave a client's session
        close waiting on the dead link, so the router goes last."""
        robots = [(n, p) for n, p in self.procs if n.startswith("robot")]
        others = [(n, p) for n, p in reversed(self.procs) if not n.startswith("robot")]
        codes: dict[str, int | None] = {}
        for tier in [robots, *([item] for item in others)]:
            for _, p in tier:
                if p.poll() is None:
                    _signal(p, signal.SIGINT)
            deadline = time.monotonic() + grace_s
            for name, p in tier:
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
    from shared.keys import RobotTopic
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
    endpoint = f"{'tls' if args.secure else 'tcp'}/127.0.0.1:{port}"
    ids = [r.robot_id for r in scenario.robots][: args.robots]
    extra = (f"r{i}" for i in itertools.count(1) if f"r{i}" not in ids)
    ids += list(itertools.islice(extra, args.robots - len(ids)))
    conn = ["--connect", endpoint]
    children = Children()
    security: Security | None = None
    if args.secure:
        try:
            security = prepare_security(args.certs, fleet=args.fleet, robot_ids=ids, log_dir=children.log_dir)
        except (ValueError, OSError) as err:
            log.error("%s", err)
            return 2
    interrupted = False
    # explicit for SIGINT too: a process started in the background inherits SIGINT ignored
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    init_logging()
    transport = None
    summary: dict[str, Any] = {}
    try:
        router_argv = ["router", "--listen", endpoint]
        if security is not None:
            router_argv += ["--config", str(security.router_config), *security.flags("router")]
        children.start("router", router_argv)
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
        if security is not None:
            edge_argv += security.flags(EDGE_CN)
        if args.rerun:
            edge_argv += ["--rerun", *args.rerun]
        children.start("edge", edge_argv)
        per = max(1, args.robots_per_process)
        if security is not None and per > 1:
            log.warning("--secure: one robot per process (each process has one identity)")
            per = 1
        for k in range(0, len(ids), per):
            group = ids[k : k + per]
            argv = ["robot", "--scenario", str(args.scenario), "--fleet", args.fleet, *conn]
            argv += ["--pose-rate-hz", str(args.pose_rate_hz), "--seed", str(args.seed + k)]
            for rid in group:
                argv += ["--id", rid]
            if security is not None:
                argv += ["--others-from", "edge", *security.flags(group[0])]
            children.start("robot-" + "-".join(group), argv)
        if security is None:
            transport = open_transport(ConnectionConfig(mode="client", connect=(endpoint,)))
            monitor = FleetMonitor(transport, args.fleet, scenario, ids)
        else:
            transport = open_transport(security.client_connection(endpoint))
            readable = (RobotTopic.POSE, RobotTopic.STATUS)  # the client role's access rules
            monitor = FleetMonitor(transport, args.fleet, scenario, ids, topics=readable)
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
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if security is not None and security.temporary:
            shutil.rmtree(security.certs, ignore_errors=True)  # no private keys left in /tmp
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
