"""`edgefleet demo`: the local multi-robot demo. Starts a Zenoh router, the edge server and N robot agents
as separate processes on 127.0.0.1, watches the fleet from its own Zenoh session (progress, ground-truth
robot-robot contacts from the robots' published true poses), then stops everything and prints a summary.

`--secure` runs it as docker-compose.yml deploys it: the router with deploy/zenoh's mutual-TLS config and
access control (default deny) on tls/127.0.0.1, every program with its own certificate (a temporary CA
from `edgefleet certs`, or `--certs DIR`), robots taking each other's positions from the edge's fleet view.

Every child is started in its own process group and stopped with SIGINT, then SIGKILL after a grace
period (edgefleet.procs), also when the demo itself is interrupted: no process is left behind.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from edgefleet.certs import CLIENT_CN, EDGE_CN, ROUTER_CN, create_pki, identities, router_config_text
from edgefleet.procs import Children, free_port, wait_for_port
from shared.flags import add_fleet_flag, add_scenario_flag, load_scenario_arg

if TYPE_CHECKING:
    from edgefleet.monitor import FleetMonitor
    from shared.maps.scenario import Scenario
    from shared.transport import ConnectionConfig, Transport

log = logging.getLogger(__name__)

ZENOH_CONFIGS = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
CLIENT_MTLS_CONFIG = ZENOH_CONFIGS / "client-mtls.json5"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=4, help="number of robot agents (default 4)")
    add_scenario_flag(p)
    p.add_argument("--duration", "--duration-s", dest="duration_s", type=float, default=60.0, help="seconds")
    add_fleet_flag(p)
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

    def client_connection(self, endpoint: str) -> ConnectionConfig:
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


def demo_robot_ids(scenario: Scenario, robots: int) -> list[str]:
    """`robots` ids: the scenario's robots first, then r1, r2, ... that it does not list."""
    ids = [r.robot_id for r in scenario.robots][:robots]
    extra = (f"r{i}" for i in itertools.count(1) if f"r{i}" not in ids)
    return ids + list(itertools.islice(extra, robots - len(ids)))


def run(args: argparse.Namespace) -> int:
    from shared.host import interrupt_on_signals
    from shared.transport import ConnectionConfig, init_logging, open_transport

    scenario = load_scenario_arg(args.scenario, log=log)
    if scenario is None:
        return 2
    if args.robots < 1:
        log.error("--robots must be >= 1, got %d", args.robots)
        return 2
    port = args.port or free_port()
    endpoint = f"{'tls' if args.secure else 'tcp'}/127.0.0.1:{port}"
    ids = demo_robot_ids(scenario, args.robots)
    children = Children()
    security: Security | None = None
    if args.secure:
        try:
            security = prepare_security(args.certs, fleet=args.fleet, robot_ids=ids, log_dir=children.log_dir)
        except (ValueError, OSError) as err:
            log.error("%s", err)
            return 2
    interrupted = False
    transport = None
    summary: dict[str, Any] = {}
    with interrupt_on_signals():
        init_logging()
        try:
            if not _start_fleet(args, children, port, endpoint, ids, security):
                return 1
            if security is None:
                transport = open_transport(ConnectionConfig(mode="client", connect=(endpoint,)))
            else:
                transport = open_transport(security.client_connection(endpoint))
            monitor = _monitor(transport, args.fleet, scenario, ids, secure=security is not None)
            log.info(
                "demo: %d robots on %s for %.0f s (router %s, logs in %s)",
                len(ids),
                scenario.name,
                args.duration_s,
                endpoint,
                children.log_dir,
            )
            summary = _watch(monitor, children, duration_s=args.duration_s, quiet=args.quiet)
        except KeyboardInterrupt:
            interrupted = True
            log.warning("interrupted: stopping the demo")
        finally:
            if transport is not None:
                transport.close()
            codes = children.stop()
            if security is not None and security.temporary:
                shutil.rmtree(security.certs, ignore_errors=True)  # no private keys left in /tmp
    summary["exit_codes"] = codes
    _report(summary, children.log_dir, args.json_summary)
    if interrupted:
        return 130
    return 0 if all(c in (0, None) for c in codes.values()) and summary.get("robots") is not None else 1


def _start_fleet(
    args: argparse.Namespace,
    children: Children,
    port: int,
    endpoint: str,
    ids: list[str],
    security: Security | None,
) -> bool:
    """Start the router (waited for until it listens: False, logged, if it does not), the edge and the
    robot processes."""
    conn = ["--connect", endpoint]
    router_argv = ["router", "--listen", endpoint]
    if security is not None:
        router_argv += ["--config", str(security.router_config), *security.flags("router")]
    children.start("router", router_argv)
    if not wait_for_port(port, 15):
        log.error("the router did not start listening on %s (log: %s)", endpoint, children.log_dir)
        return False
    edge_argv = ["edge", "--scenario", str(args.scenario), "--fleet", args.fleet, "--seed", str(args.seed)]
    edge_argv += [*conn, "--metrics-json", str(children.log_dir / "edge-metrics.json")]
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
    return True


def _monitor(
    transport: Transport, fleet: str, scenario: Scenario, ids: list[str], *, secure: bool
) -> FleetMonitor:
    from edgefleet.monitor import FleetMonitor
    from shared.keys import RobotTopic

    if not secure:
        return FleetMonitor(transport, fleet, scenario, ids)
    readable = (RobotTopic.POSE, RobotTopic.STATUS)  # the client role's access rules
    return FleetMonitor(transport, fleet, scenario, ids, topics=readable)


def _watch(monitor: FleetMonitor, children: Children, *, duration_s: float, quiet: bool) -> dict[str, Any]:
    """Watch the fleet for `duration_s` (a progress line every 5 s unless `quiet`; until a process
    exits early); the monitor's summary."""
    t0 = time.monotonic()
    next_line = t0 + 5.0
    while (elapsed := time.monotonic() - t0) < duration_s:
        monitor.poll()
        dead = children.failed()
        if dead:
            log.error("a process exited early: %s (logs in %s)", ", ".join(dead), children.log_dir)
            break
        if not quiet and time.monotonic() >= next_line:
            next_line += 5.0
            print(f"[{elapsed:5.1f} s] {monitor.progress_line()}", flush=True)
        time.sleep(0.05)
    monitor.poll()
    summary = monitor.summary(duration_s=min(time.monotonic() - t0, duration_s))
    summary["edge_metrics"] = monitor.query_metrics()
    return summary


def _report(summary: dict[str, Any], log_dir: Path, json_summary: Path | None) -> None:
    """Print the summary of a demo that ran (and write it to `json_summary`), with the edge's own last
    metrics where it wrote them."""
    if summary.get("robots") is None:
        return
    metrics_file = log_dir / "edge-metrics.json"
    if metrics_file.exists():
        summary["edge_metrics"] = json.loads(metrics_file.read_text()) or summary.get("edge_metrics")
    _add_edge_figures(summary)
    print(format_summary(summary))
    if json_summary:
        json_summary.write_text(json.dumps(summary, indent=2, default=_jsonable))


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
