"""`edgefleet robot`: one or more robot agents (one Zenoh session each) ticked by one fixed-rate loop.

Runs until SIGINT/SIGTERM (or `--duration-s`), then closes every agent and session and exits 0.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from robot_agent.clock_ping import ClockPinger
from shared.bounds import DEFAULT_MAX_LEASE_S
from shared.flags import (
    add_fleet_flag,
    add_loop_priority_flag,
    add_scenario_flag,
    load_scenario_arg,
    loop_priority_problem,
)
from shared.transport.flags import add_connection_flags

if TYPE_CHECKING:
    from robot_agent.agent import AgentConfig, RobotAgent
    from shared.maps.scenario import Scenario
    from shared.transport import ConnectionConfig, Transport, ZenohTransport

log = logging.getLogger(__name__)

DEFAULT_SCENARIO = Path("scenarios/warehouse-small.toml")
SENSOR_BEAMS = 180  # AgentConfig.sensor_beams
LINK_LEASE_S = 1.5  # transport.link.tx.lease: a frozen robot is noticed after this long (docs/design.md)
COMMAND_TIMEOUT_S = 0.5  # AgentConfig.command_timeout_s


SAFETY_DISTANCE_M = 0.3  # robot_agent.safety.SafetyConfig's default (numpy stays out of `--help`)


def add_arguments(p: argparse.ArgumentParser) -> None:
    _add_fleet_arguments(p)
    _add_control_arguments(p)
    add_connection_flags(p, default_mode="client")


def _add_fleet_arguments(p: argparse.ArgumentParser) -> None:
    """Which robots, where, and what they publish."""
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", action="append", dest="ids", metavar="ID", help="robot id (repeatable)")
    who.add_argument(
        "--count",
        type=int,
        metavar="N",
        help="run N robots: the scenario's first, then r5, r6, ... at free start cells",
    )
    add_scenario_flag(p, default=DEFAULT_SCENARIO, help=f"scenario TOML (default {DEFAULT_SCENARIO})")
    add_fleet_flag(p, help="fleet name, the key namespace (default demo)")
    p.add_argument("--rate-hz", type=float, default=20.0, help="control rate, Hz (default 20)")
    p.add_argument(
        "--pose-rate-hz", type=float, default=10.0, help="pose publication rate, 10-50 Hz (default 10)"
    )
    p.add_argument(
        "--duration-s", type=float, default=0.0, help="stop after this long (0: until SIGINT/SIGTERM)"
    )
    p.add_argument(
        "--sensor-beams",
        type=int,
        default=SENSOR_BEAMS,
        help=f"range-sensor beams over the full circle (default {SENSOR_BEAMS})",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the first robot's noise (the next get +1, ...)"
    )
    p.add_argument(
        "--safety-distance",
        type=float,
        default=SAFETY_DISTANCE_M,
        metavar="M",
        help=f"the gap kept from other robots' discs, m (default {SAFETY_DISTANCE_M:g}; 0: off)",
    )
    p.add_argument(
        "--link-lease-s",
        type=float,
        default=LINK_LEASE_S,
        help=f"Zenoh link lease: how soon peers notice a frozen robot, s (default {LINK_LEASE_S})",
    )


def _add_control_arguments(p: argparse.ArgumentParser) -> None:
    """How each robot is driven: on board or from the edge, and its control loop's timing."""
    p.add_argument(
        "--control",
        choices=["onboard", "central"],
        default="onboard",
        help="onboard: the robot runs its tracker and behaviours (default); central: it streams pose and "
        "scan every tick and drives the wheel commands of `edgefleet central`",
    )
    p.add_argument(
        "--command-timeout-s",
        type=float,
        default=COMMAND_TIMEOUT_S,
        help=f"central control: stop without a wheel command this recent, s (default {COMMAND_TIMEOUT_S})",
    )
    p.add_argument(
        "--others-from",
        choices=["poses", "edge"],
        default="poses",
        help="where other robots' positions come from: their pose keys (default), or the edge's fleet "
        "view (for a router whose access rules let a robot read only its own keys)",
    )
    add_loop_priority_flag(
        p,
        default=0,
        help="run the control loop under SCHED_FIFO at this priority, as a real-time control loop, so it "
        "keeps its rate on a busy host (needs CAP_SYS_NICE; below --net-priority, so the loop does not "
        "hold up its own messages; default 0: normal priority)",
    )
    p.add_argument(
        "--loop-phase",
        type=float,
        default=None,
        metavar="F",
        help="start each control round F periods (0 <= F < 1) after a whole multiple of the period on "
        "the wall clock, so the loops of several robot processes on one host take turns (default: "
        "start at once)",
    )
    p.add_argument(
        "--max-lease-s",
        type=float,
        default=DEFAULT_MAX_LEASE_S,
        metavar="S",
        help="refuse a route leased for longer than this: a lease that never runs out is none "
        f"(default {DEFAULT_MAX_LEASE_S:g})",
    )


def _check(args: argparse.Namespace) -> str | None:
    if not (math.isfinite(args.rate_hz) and 0 < args.rate_hz <= 200):
        return f"--rate-hz must be in (0, 200], got {args.rate_hz}"
    if not (math.isfinite(args.pose_rate_hz) and 10 <= args.pose_rate_hz <= 50):
        return f"--pose-rate-hz must be in [10, 50], got {args.pose_rate_hz}"
    if not (math.isfinite(args.duration_s) and args.duration_s >= 0):
        return f"--duration-s must be >= 0, got {args.duration_s}"
    if not (math.isfinite(args.link_lease_s) and args.link_lease_s > 0):
        return f"--link-lease-s must be > 0, got {args.link_lease_s}"
    if not (math.isfinite(args.command_timeout_s) and args.command_timeout_s > 0):
        return f"--command-timeout-s must be > 0, got {args.command_timeout_s}"
    if not (math.isfinite(args.max_lease_s) and args.max_lease_s > 0):
        return f"--max-lease-s must be > 0, got {args.max_lease_s}"
    if not (math.isfinite(args.safety_distance) and args.safety_distance >= 0):
        return f"--safety-distance must be >= 0 m, got {args.safety_distance}"
    if not 1 <= args.sensor_beams <= 4096:
        return f"--sensor-beams must be in [1, 4096], got {args.sensor_beams}"
    if args.count is not None and args.count < 1:
        return f"--count must be at least 1, got {args.count}"
    if args.ids is not None and len(set(args.ids)) != len(args.ids):
        return f"--id values must differ, got {args.ids}"
    if args.loop_phase is not None and not (math.isfinite(args.loop_phase) and 0 <= args.loop_phase < 1):
        return f"--loop-phase must be in [0, 1), got {args.loop_phase}"
    return loop_priority_problem(args.loop_priority, args.net_priority)


def robot_ids(scenario: Any, *, ids: list[str] | None, count: int | None) -> list[str]:
    """The ids to run: `ids` as given, or `count` ids (the scenario's robots first, then r5, r6, ...)."""
    if ids is not None:
        return list(ids)
    assert count is not None
    out = [r.robot_id for r in scenario.robots][:count]
    k = len(scenario.robots) + 1
    while len(out) < count:
        if f"r{k}" not in out:
            out.append(f"r{k}")
        k += 1
    return out


class _Setup(NamedTuple):
    """What the flags name, checked: the scenario, each robot's start pose, the connection."""

    scenario: Scenario
    starts: dict[str, tuple[float, float, float]]
    conn: ConnectionConfig


def _setup(args: argparse.Namespace) -> _Setup | None:
    """The scenario, robots and connection the flags name; None once what is wrong is logged."""
    from robot_agent.fleet import starts_by_id
    from shared.keys import validate_fleet, validate_robot_id
    from shared.transport import connection_from_args

    try:
        validate_fleet(args.fleet)
    except ValueError as err:
        log.error("%s", err)
        return None
    scenario = load_scenario_arg(args.scenario, log=log)
    if scenario is None:
        return None
    try:
        ids = [validate_robot_id(i) for i in robot_ids(scenario, ids=args.ids, count=args.count)]
        starts = starts_by_id(scenario, ids)
        conn = connection_from_args(args, lease_s=args.link_lease_s)
    except ValueError as err:
        log.error("%s", err)
        return None
    return _Setup(scenario, starts, conn)


def agent_config(args: argparse.Namespace, rate_hz: float) -> AgentConfig:
    """Every agent's AgentConfig: the flags, at control rate `rate_hz`."""
    from robot_agent.agent import AgentConfig
    from robot_agent.safety import SafetyConfig

    return AgentConfig(
        rate_hz=rate_hz,
        pose_rate_hz=args.pose_rate_hz,
        sensor_beams=args.sensor_beams,
        control=args.control,
        command_timeout_s=args.command_timeout_s,
        others_from=args.others_from,
        max_lease_s=args.max_lease_s,
        safety=SafetyConfig(distance_m=args.safety_distance),
    )


def run(args: argparse.Namespace) -> int:
    # heavy imports here, so `edgefleet --help` stays fast
    from robot_agent import kernels
    from shared.host import prompt_callbacks, stop_on_signals
    from shared.transport import init_logging

    problem = _check(args)
    if problem:
        log.error("%s", problem)
        return 2
    setup = _setup(args)
    if setup is None:
        return 2
    rate_hz = max(args.rate_hz, args.pose_rate_hz)
    if rate_hz > args.rate_hz:
        log.info("control rate raised to the pose rate, %.0f Hz (at most one pose per control tick)", rate_hz)
    config = agent_config(args, rate_hz)
    if args.control == "central":
        log.info("central control: pose and scan every tick, wheel commands from `edgefleet central`")

    kernels.warm_up()  # compiled (or loaded from numba's cache) now, not in the first tick
    init_logging()
    prompt_callbacks()
    stop = threading.Event()
    transports: list[ZenohTransport] = []
    agents: list[RobotAgent] = []
    with stop_on_signals(stop):
        try:
            if not _start_agents(args, setup, config, transports, agents):
                return 1
            return _drive(args, agents, transports[0], rate_hz, stop)
        finally:
            for agent in agents:
                agent.close()
            for transport in transports:
                transport.close()


def _start_agents(
    args: argparse.Namespace,
    setup: _Setup,
    config: AgentConfig,
    transports: list[ZenohTransport],
    agents: list[RobotAgent],
) -> bool:
    """One session and agent per robot, into `transports` and `agents`; False (logged) when a session
    cannot be opened."""
    from robot_agent.agent import RobotAgent
    from shared.transport import open_transport

    scenario, conn = setup.scenario, setup.conn
    for k, robot_id in enumerate(setup.starts):
        try:
            transport = open_transport(conn)
        except Exception as err:  # zenoh raises its own ZError (no route to the router, bad config)
            log.error("%s: cannot open a Zenoh session (%s): %s", robot_id, conn.connect or conn.mode, err)
            return False
        transports.append(transport)
        agent = RobotAgent(
            robot_id,
            scenario,
            transport,
            fleet=args.fleet,
            config=config,
            seed=args.seed + k,
            start=setup.starts[robot_id],
        )
        agents.append(agent)
        x, y, theta = agent.robot.pose
        log.info(
            "%s: started at (%.2f, %.2f) heading %.0f deg on %s, fleet %s",
            robot_id,
            x,
            y,
            math.degrees(theta),
            scenario.name,
            args.fleet,
        )
    return True


def _drive(
    args: argparse.Namespace,
    agents: list[RobotAgent],
    transport: Transport,
    rate_hz: float,
    stop: threading.Event,
) -> int:
    """Tick `agents` until `stop` (or `--duration-s`), their clocks kept by pings over `transport`."""
    from robot_agent.fleet import run_loop
    from shared.host import freeze_startup_heap
    from shared.keys import Keys

    def hand_clock(offset_ns: int, rtt_ns: int) -> None:
        for agent in agents:
            agent.set_clock(offset_ns, rtt_ns)

    pinger = ClockPinger(transport, Keys(args.fleet).clock(), hand_clock)
    pinger.start()
    try:
        log.debug("%d start-up objects exempt from garbage collection", freeze_startup_heap())
        ticks = run_loop(
            agents,
            rate_hz=rate_hz,
            stop=stop,
            duration_s=args.duration_s,
            priority=args.loop_priority,
            phase=args.loop_phase,
        )
    finally:
        pinger.stop()
    log.info("stopping %d robot(s) after %d ticks", len(agents), ticks)
    for agent in agents:
        log.info("%s: published %d poses", agent.robot_id, agent.poses_published)
    return 0
