"""`edgefleet edge`: run the edge server for one fleet until SIGINT/SIGTERM (or `--duration-s`)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from shared.bounds import DEFAULT_MAX_LEASE_S
from shared.flags import (
    add_fleet_flag,
    add_loop_priority_flag,
    add_planner_nice_flag,
    add_scenario_flag,
    load_scenario_arg,
    loop_priority_problem,
)
from shared.transport.flags import add_connection_flags

if TYPE_CHECKING:
    from edge_server.config import EdgeConfig
    from edge_server.rerun_view import RerunView

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_flag(p, help="scenario TOML (map, robots, stations)")
    add_fleet_flag(p, help="fleet name (the key namespace)")
    p.add_argument("--edge-id", default="edge-1")
    p.add_argument(
        "--planner",
        default="tiered",
        help="planner name (default tiered: the exact shortest path, sa where it conflicts with others)",
    )
    p.add_argument("--plan-period-s", type=float, default=0.5)
    p.add_argument("--plan-iterations", type=int, default=100)
    p.add_argument(
        "--lease-s",
        type=float,
        default=3.0,
        help="route lease, s (default 3; robots refuse one over their --max-lease-s, default 120)",
    )
    p.add_argument("--no-tasks", action="store_true", help="do not generate goals; only serve client goals")
    p.add_argument("--no-separation", action="store_true", help="plan without other robots' routes")
    p.add_argument(
        "--no-fast-goals",
        action="store_true",
        help="a new goal waits for the planning tick (default: a quick route at once, refined by the tick)",
    )
    p.add_argument(
        "--no-deadlock-resolution",
        action="store_true",
        help="leave robots blocked by others to the planner (default: a detour, or one yields by priority)",
    )
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: until signalled)")
    p.add_argument(
        "--rerun", nargs="+", metavar=("MODE", "FILE"), help="live view: spawn | serve | save FILE"
    )
    p.add_argument("--metrics-json", type=Path, help="write the final metrics snapshot here on exit")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--planner-threads",
        type=int,
        default=1,
        help="torch threads for the planner (default 1: the loop and the robots keep a core)",
    )
    p.add_argument(
        "--planner-worker",
        choices=["process", "thread"],
        default="process",
        help="plan in a child process below the loop's CPU priority (default), or in a thread of the "
        "edge's own process",
    )
    add_planner_nice_flag(p, help="how much the planner process lowers its CPU priority (default 10)")
    add_loop_priority_flag(
        p,
        default=0,
        help="run the edge's loop (ingest, fusion, the repair of the routes a sighting blocks, quick routes "
        "for new goals) under SCHED_FIFO at this priority, below --net-priority, so it does not wait "
        "behind the host's other work (needs CAP_SYS_NICE; default 0: normal priority)",
    )
    p.add_argument(
        "--state",
        type=Path,
        metavar="FILE",
        help="durable state: resume from FILE if it holds one, save to it on change (about every 1 s)",
    )
    p.add_argument(
        "--standby",
        action="store_true",
        help="start as a standby: follow the active edge, take over when its liveliness token goes "
        "(give it its own --edge-id, e.g. edge-2)",
    )
    add_connection_flags(p)


def _view(spec: list[str] | None) -> RerunView | None:
    if not spec:
        return None
    from edge_server.rerun_view import RerunView

    mode = spec[0]
    if mode == "save":
        if len(spec) != 2:
            raise SystemExit("--rerun save needs a FILE")
        return RerunView("save", path=Path(spec[1]))
    if mode in ("spawn", "serve") and len(spec) == 1:
        return RerunView(mode)  # type: ignore[arg-type]
    raise SystemExit(f"--rerun must be spawn, serve or save FILE, got {' '.join(spec)}")


def edge_config(args: argparse.Namespace) -> EdgeConfig:
    """The EdgeConfig the flags describe."""
    from dataclasses import replace

    from edge_server.config import EdgeConfig, PlanningConfig
    from edge_server.deadlock import DeadlockConfig
    from edge_server.routes import RouteConfig

    planning = PlanningConfig(
        planner=args.planner,
        period_s=args.plan_period_s,
        iterations=args.plan_iterations,
        separation=not args.no_separation,
        fast_goals=not args.no_fast_goals,
        process=args.planner_worker == "process",
        nice=args.planner_nice,
        threads=args.planner_threads,
    )
    return EdgeConfig(
        fleet=args.fleet,
        edge_id=args.edge_id,
        planning=planning,
        tasks=not args.no_tasks,
        seed=args.seed,
        routes=replace(RouteConfig(), lease_s=args.lease_s),
        state_path=args.state,
        standby=args.standby,
        deadlock=DeadlockConfig(enabled=not args.no_deadlock_resolution),
        loop_priority=args.loop_priority,
    )


def run(args: argparse.Namespace) -> int:
    from edge_server.server import EdgeServer
    from shared.host import freeze_startup_heap, prompt_callbacks, stop_on_signals, watch_pauses
    from shared.transport import connection_from_args, init_logging, open_transport

    if not (math.isfinite(args.lease_s) and 0 < args.lease_s <= DEFAULT_MAX_LEASE_S):
        log.error(
            "--lease-s must be in (0, %g] (what robots accept by default), got %s",
            DEFAULT_MAX_LEASE_S,
            args.lease_s,
        )
        return 2
    problem = loop_priority_problem(args.loop_priority, args.net_priority)
    if problem:
        log.error("%s", problem)
        return 2
    scenario = load_scenario_arg(args.scenario, log=log)
    if scenario is None:
        return 2
    cfg = edge_config(args)
    init_logging()
    prompt_callbacks()
    if args.planner_threads > 0:
        import torch

        torch.set_num_threads(args.planner_threads)
    try:
        transport = open_transport(connection_from_args(args, lease_s=2.0))
    except ValueError as err:
        log.error("%s", err)
        return 2
    view = _view(args.rerun)
    stop = threading.Event()
    with stop_on_signals(stop):
        server = EdgeServer(transport, scenario, cfg, view=view)
        server.configure()  # the resumed state is part of the start-up heap that is frozen next
        log.debug("%d start-up objects exempt from garbage collection", freeze_startup_heap())
        watch = watch_pauses()  # the pauses while serving
        try:
            server.start()
            stop.wait(args.duration_s if args.duration_s > 0 else None)
        finally:
            server.stop()
            if args.metrics_json:
                args.metrics_json.write_text(json.dumps(server.snapshot(server.clock_ns()), indent=2))
            if view is not None:
                view.close()
            transport.close()
            watch.close()
    log.info("edge stopped (longest garbage-collector pause %.1f ms)", 1e3 * watch.max_pause_s)
    return 0
