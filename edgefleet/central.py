"""`edgefleet central`: the edge-side controller host of central control mode, the baseline the edge split
is measured against.

It runs beside the edge server. Robots started with `edgefleet robot --control central` stream their pose
and raw range scan every control tick; for each scan this host runs exactly the decision the robot would
run on board (the same `Brain`: route lease, fuzzy tracker and behaviours, with the robot's own tuning)
and sends the wheel command back at once on the robot's cmd key. It also turns the scans into sightings
with the robot's own evidence filter and publishes them on the robot's sightings key, so the edge
server's map fusion works unchanged. Routes still come from the edge server on each robot's route key.

Nothing runs in a transport callback: scans and routes queue in `Inbox`es that the host's loop drains,
taking at most the newest scan of each robot per pass. Every payload is decoded strictly; a bad one is
counted, logged once per cause, and dropped.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from shared.codec import DecodeError, decode_for_key, encode
from shared.flags import add_fleet_flag, add_scenario_flag, load_scenario_arg
from shared.host import stop_on_signals
from shared.keys import Keys, RobotTopic
from shared.messages import Route, Scan, WheelCommand
from shared.participant import Declarations, RejectLog
from shared.transport import Inbox, Publisher, Received, Transport
from shared.transport.flags import add_connection_flags

if TYPE_CHECKING:
    from robot_agent.agent import AgentConfig
    from robot_agent.brain import Brain
    from shared.maps.scenario import Scenario

log = logging.getLogger(__name__)

DEFAULT_SCENARIO = Path("scenarios/warehouse-small.toml")
MAX_ROBOTS = 256  # robots beyond this many are ignored (a flood of made-up ids cannot grow the host)
LOG_EVERY_S = 10.0


@dataclass
class _Robot:
    """What the host keeps per robot: its decision step, its publishers and its latest pose."""

    brain: Brain
    cmd_pub: Publisher
    sightings_pub: Publisher
    cmd_seq: int = 0
    pose_xy: tuple[float, float] | None = None
    pose_seen_ns: int = 0  # host clock


@dataclass
class CentralStats:
    """Counters of one host run."""

    scans_processed: int = 0
    scans_superseded: int = 0  # a newer scan of the same robot came in the same pass
    commands_sent: int = 0
    sightings_sent: int = 0
    robots_refused: int = 0  # payloads of robots beyond max_robots
    bad_payloads: collections.Counter[str] = field(default_factory=collections.Counter)


class CentralController:
    """The per-robot decision steps of every centrally controlled robot of a fleet, on `transport`.

    `config` must be the robots' own `AgentConfig` (the defaults of `edgefleet robot`): its pilot,
    evidence and speed tuning make the host's decision the on-board one.
    """

    def __init__(
        self,
        scenario: Scenario,
        transport: Transport,
        *,
        fleet: str = "demo",
        config: AgentConfig | None = None,
        max_robots: int = MAX_ROBOTS,
        scan_inbox_len: int = 10_000,
    ) -> None:
        # The control stack is imported here, not with the module: cli.py imports every command's module
        # to build its parser, and the pilot's imports would make every `edgefleet` command start slowly.
        from robot_agent.agent import AgentConfig, build_brain
        from robot_agent.brain import scan_arrays

        self._build_brain = build_brain
        self._scan_arrays = scan_arrays
        self.scenario = scenario
        self.transport = transport
        self.keys = Keys(fleet)
        self.config = config or AgentConfig()
        self.max_robots = max_robots
        self.robots: dict[str, _Robot] = {}
        self.stats = CentralStats()
        self._scan_inbox: Inbox[Received] = Inbox(scan_inbox_len)
        self._route_inbox: Inbox[Received] = Inbox(1024)
        self._rejects = RejectLog(log)
        self.stats.bad_payloads = self._rejects.counts
        self._declared = Declarations()
        self._declared.keep(transport.subscribe(self.keys.all_robots(RobotTopic.ROUTE), self._route_inbox))
        self._declared.keep(transport.subscribe(self.keys.all_robots(RobotTopic.SCAN), self._scan_inbox))

    # --- the loop ---------------------------------------------------------------------------------------

    def serve(
        self, stop: threading.Event, *, wait_s: float = 0.02, clock: Callable[[], int] = time.time_ns
    ) -> None:
        """Answer scans as they arrive until `stop` is set (waits at most `wait_s` for one)."""
        next_log = time.monotonic() + LOG_EVERY_S
        while not stop.is_set():
            first = self._scan_inbox.get(wait_s)
            self._process(clock(), [first] if first is not None else [])
            if time.monotonic() >= next_log:
                next_log += LOG_EVERY_S
                self.log_stats()

    def poll(self, now_ns: int) -> int:
        """Take in the routes and answer the newest scan of each robot that arrived, without waiting;
        `now_ns` is the decision's clock (leases, behaviour timers). Returns the commands sent."""
        return self._process(now_ns, [])

    @property
    def routes_queued(self) -> int:
        """Route samples received and not yet taken in (the next `poll` or scan takes them)."""
        return len(self._route_inbox)

    def _process(self, now_ns: int, first: list[Received]) -> int:
        if self._declared.closed:
            return 0
        # routes first, as on board: a scan is decided on the newest route the host has
        for sample in self._route_inbox.drain():
            self._take_route(sample, now_ns)
        newest: dict[str, Scan] = {}
        samples = first + self._scan_inbox.drain()
        for sample in reversed(samples):  # newest first; older scans of a robot already answered are skipped
            if sample.key in newest:
                self.stats.scans_superseded += 1
                continue
            try:
                msg = decode_for_key(sample.key, sample.payload)
            except DecodeError as err:
                self._bad(sample.key, err)
                continue
            assert isinstance(msg, Scan)
            newest[sample.key] = msg
        sent = 0
        for scan in reversed(newest.values()):  # in arrival order
            robot = self._robot(scan.robot_id)
            if robot is not None:
                robot.pose_xy, robot.pose_seen_ns = (scan.x_m, scan.y_m), now_ns
        for scan in reversed(newest.values()):
            robot = self._robot(scan.robot_id)
            if robot is not None:
                self._answer(robot, scan, now_ns)
                sent += 1
        return sent

    def _answer(self, robot: _Robot, scan: Scan, now_ns: int) -> None:
        """Decide on `scan` as the robot would on board, send the command, then the sightings if due."""
        brain = robot.brain
        pose, angles, ranges = self._scan_arrays(scan)
        others = self._others(scan.robot_id, now_ns)  # the safety distance is kept from them, as on board
        cmd = brain.decide(now_ns, pose, angles, ranges, max_range_m=scan.max_range_m, robots=others)
        lease = brain.routes.lease
        route_term, route_seq = lease.order if lease is not None else (0, -1)
        robot.cmd_seq += 1
        msg = WheelCommand(
            scan.robot_id,
            robot.cmd_seq,
            now_ns,
            cmd.v_mps,
            cmd.w_radps,
            for_seq=scan.seq,
            mode=cmd.mode,
            route_term=route_term,
            route_seq=route_seq,
        )
        robot.cmd_pub.put(encode(msg))
        self.stats.scans_processed += 1
        self.stats.commands_sent += 1
        # the evidence is stamped with the scan's time, as the robot would stamp it
        sightings = brain.sightings(
            scan.stamp_ns,
            pose,
            angles,
            ranges,
            max_range_m=scan.max_range_m,
            robots=others,
        )
        if sightings is not None:
            robot.sightings_pub.put(encode(sightings))
            self.stats.sightings_sent += 1

    def _take_route(self, sample: Received, now_ns: int) -> None:
        try:
            msg = decode_for_key(sample.key, sample.payload)
        except DecodeError as err:
            self._bad(sample.key, err)
            return
        assert isinstance(msg, Route)
        robot = self._robot(msg.robot_id)
        if robot is not None and robot.brain.offer_route(
            msg, now_ns=now_ns, received_wall_ns=sample.received_ns
        ):
            log.debug("%s: route %d (term %d) taken over", msg.robot_id, msg.seq, msg.term)

    def _others(self, robot_id: str, now_ns: int) -> list[tuple[float, float, float]]:
        """(x_m, y_m, radius_m) of the other robots whose latest scan is fresh (their known poses)."""
        max_age_ns = self.config.pose_max_age_s * 1e9
        return [
            (r.pose_xy[0], r.pose_xy[1], r.brain.pilot.params.radius_m)
            for rid, r in self.robots.items()
            if rid != robot_id and r.pose_xy is not None and now_ns - r.pose_seen_ns <= max_age_ns
        ]

    def _robot(self, robot_id: str) -> _Robot | None:
        robot = self.robots.get(robot_id)
        if robot is not None:
            return robot
        if len(self.robots) >= self.max_robots:
            self.stats.robots_refused += 1
            if self.stats.robots_refused == 1:
                log.warning("more than %d robots: ignoring %s and any others", self.max_robots, robot_id)
            return None
        robot = _Robot(
            brain=self._build_brain(robot_id, self.scenario, self.config),
            cmd_pub=self._publisher(self.keys.cmd(robot_id)),
            sightings_pub=self._publisher(self.keys.sightings(robot_id)),
        )
        self.robots[robot_id] = robot
        log.info("%s: controlling it centrally", robot_id)
        return robot

    def _publisher(self, key: str) -> Publisher:
        # commands and sightings are periodic: a lost one is replaced within a tick; never block the loop
        return self._declared.keep_publisher(self.transport.publisher(key, droppable=True))

    def _bad(self, key: str, err: DecodeError) -> None:
        self._rejects.add(key, err)

    def log_stats(self) -> None:
        s = self.stats
        log.info(
            "%d robot(s): %d scans answered (%d superseded), %d sightings, %d bad payloads",
            len(self.robots),
            s.scans_processed,
            s.scans_superseded,
            s.sightings_sent,
            sum(s.bad_payloads.values()),
        )

    def close(self) -> None:
        """Undeclare the subscribers and publishers (the transport stays open)."""
        self._declared.close()


# --- the command -----------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_flag(p, default=DEFAULT_SCENARIO, help=f"scenario TOML (default {DEFAULT_SCENARIO})")
    add_fleet_flag(p, help="fleet name, the key namespace (default demo)")
    p.add_argument(
        "--duration-s", type=float, default=0.0, help="stop after this long (0: until SIGINT/SIGTERM)"
    )
    p.add_argument(
        "--max-robots", type=int, default=MAX_ROBOTS, help=f"robots served at most (default {MAX_ROBOTS})"
    )
    add_connection_flags(p, default_mode="client")


def run(args: argparse.Namespace) -> int:
    from shared.host import prompt_callbacks
    from shared.keys import validate_fleet
    from shared.transport import connection_from_args, init_logging, open_transport

    if not (math.isfinite(args.duration_s) and args.duration_s >= 0):
        log.error("--duration-s must be >= 0, got %s", args.duration_s)
        return 2
    if args.max_robots < 1:
        log.error("--max-robots must be at least 1, got %d", args.max_robots)
        return 2
    try:
        validate_fleet(args.fleet)
    except ValueError as err:
        log.error("%s", err)
        return 2
    scenario = load_scenario_arg(args.scenario, log=log)
    if scenario is None:
        return 2
    try:
        conn = connection_from_args(args)
    except ValueError as err:
        log.error("%s", err)
        return 2
    init_logging()
    prompt_callbacks()
    try:
        transport = open_transport(conn)
    except Exception as err:  # zenoh raises its own ZError (no route to the router, bad config)
        log.error("cannot open a Zenoh session (%s): %s", conn.connect or conn.mode, err)
        return 1
    stop = threading.Event()
    timer = threading.Timer(args.duration_s, stop.set) if args.duration_s > 0 else None
    try:
        host = CentralController(scenario, transport, fleet=args.fleet, max_robots=args.max_robots)
        try:
            log.info("central controller for fleet %s on %s", args.fleet, scenario.name)
            with stop_on_signals(stop):
                if timer is not None:
                    timer.start()
                host.serve(stop)
            host.log_stats()
        finally:
            host.close()
    finally:
        if timer is not None:
            timer.cancel()
        transport.close()
    return 0


__all__ = ["CentralController", "CentralStats", "add_arguments", "run"]
