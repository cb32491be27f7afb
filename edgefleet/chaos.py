"""`edgefleet chaos`: run one fault scenario against a real fleet and report what it cost, as JSON.

It starts a Zenoh router on a free port, the edge server (and a standby edge where the scenario needs
one), every robot in its own process behind its own link emulator (shared.linkemu), and an observer
session (FleetMonitor + chaos_scenarios.GroundTruth). Once every robot drives its first route and the
fleet has settled it injects the fault (edgefleet.chaos_scenarios), waits for recovery, keeps watching
for the rest of `--duration`, then freezes the robots (SIGSTOP) so that every sighting in flight lands,
compares what the robots published with what the edge integrated, and stops everything. hostile-peer
kills nothing: a hostile client session attacks the fleet instead (edgefleet.hostile), and a fleet process
that exits is one of its findings (`crashed`) rather than the end of the run.

Exit 0 when the scenario ran (its findings are in the JSON), 2 on bad arguments, 3 when the scenario needs
a feature this build lacks (the JSON says which, under "error"), 1 when the fleet could not be run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from edge_server import edge_cli
from edge_server.ledger import held_after
from edgefleet.chaos_hostile import HostilePeerAttack
from edgefleet.chaos_scenarios import BASIC_FAULTS, Fault, FaultWindow, GroundTruth
from edgefleet.monitor import FleetMonitor
from edgefleet.procs import Children, free_port
from robot_agent.agent_cli import robot_ids
from shared.keys import Keys
from shared.linkemu import LinkEmulator
from shared.maps import MapFormatError
from shared.maps.scenario import Scenario, load_scenario
from shared.transport import (
    ConnectionConfig,
    Inbox,
    PresenceEvent,
    ZenohTransport,
    init_logging,
    open_transport,
)

log = logging.getLogger(__name__)

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "warehouse-small.toml"
_ALL: tuple[type[Fault], ...] = (*BASIC_FAULTS, HostilePeerAttack)
FAULTS: dict[str, type[Fault]] = {f.name: f for f in _ALL}
"""Every scenario, by name."""
SCENARIOS = tuple(FAULTS)
POLL_S = 0.05
SIGHTINGS_SETTLE_S = 4.0
"""Before the sightings are compared, the edge gets this long to close its ledger's gaps (its repairs ask
the robots' caches, about 1.5 s after a gap opens)."""
EXIT_UNAVAILABLE = 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, choices=SCENARIOS, help="the fault to inject")
    p.add_argument("--robots", type=int, default=4, help="robots, one process and link each (default 4)")
    p.add_argument("--json", type=Path, required=True, metavar="FILE", help="write the findings here")
    p.add_argument(
        "--duration",
        "--duration-s",
        dest="duration_s",
        type=float,
        default=None,
        help="seconds the fleet runs once ready, the fault included (longer if recovery takes longer; "
        "default 30, hostile-peer 90)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenario-file", type=Path, default=DEFAULT_SCENARIO, help="map scenario TOML")
    p.add_argument("--fleet", default="chaos")
    p.add_argument("--settle-s", type=float, default=4.0, help="driving before the fault (default 4)")
    p.add_argument("--fault-s", type=float, default=5.0, help="freeze and link-cut length (default 5)")
    p.add_argument("--link-lease-s", type=float, default=2.0, help="robots' Zenoh link lease (default 2)")
    p.add_argument("--route-lease-s", type=float, default=3.0, help="the edge's route lease (default 3)")
    p.add_argument("--recovery-timeout-s", type=float, default=30.0)
    p.add_argument("--startup-timeout-s", type=float, default=120.0)
    p.add_argument("--log-dir", type=Path, default=None, help="process logs (default: a temporary folder)")


@dataclass(frozen=True)
class ChaosSettings:
    """One chaos run (times in seconds)."""

    scenario: str
    robots: int = 4
    duration_s: float = 30.0
    seed: int = 0
    scenario_file: Path = DEFAULT_SCENARIO
    fleet: str = "chaos"
    settle_s: float = 4.0
    fault_s: float = 5.0
    link_lease_s: float = 2.0
    route_lease_s: float = 3.0
    recovery_timeout_s: float = 30.0
    startup_timeout_s: float = 120.0
    log_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="edgefleet-chaos-")))


def edge_flags() -> set[str]:
    """The option strings `edgefleet edge` accepts in this build (to tell which features exist)."""
    parser = argparse.ArgumentParser(add_help=False)
    edge_cli.add_arguments(parser)
    return {s for action in parser._actions for s in action.option_strings}


class ChaosRig:
    """The processes, links and observer of one run; `close()` stops them all."""

    def __init__(self, settings: ChaosSettings, scenario: Scenario) -> None:
        self.settings = settings
        self.scenario = scenario
        self.keys = Keys(settings.fleet)
        settings.log_dir.mkdir(parents=True, exist_ok=True)
        self.children = Children(log_dir=settings.log_dir)
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.robot_ids = robot_ids(scenario, ids=None, count=settings.robots)
        self.emulators: dict[str, LinkEmulator] = {}
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.robot_proc: dict[str, str] = {}  # robot id -> process name
        self.expected_dead: set[int] = set()  # pids this run killed on purpose
        self.frozen: set[int] = set()
        self.flags = edge_flags()
        self.transport: ZenohTransport | None = None
        self.monitor: FleetMonitor | None = None
        self._truth: GroundTruth | None = None
        self._presence: Inbox[PresenceEvent] = Inbox(maxlen=100_000)
        self.presence: list[tuple[int, str, str, bool]] = []  # (received_ns, kind, id, alive)
        self.fault_ns = 0
        self.sightings_at_fault: dict[str, int] = {}
        self.tolerate_exits = False  # record exited processes in `crashed` instead of giving up the run
        self.crashed: dict[str, tuple[int | None, int]] = {}  # process name -> (exit status, when: wall ns)
        self.closers: list[Callable[[], None]] = []  # run first by close() (a fault's own sessions)

    @property
    def truth(self) -> GroundTruth:
        assert self._truth is not None, "connect_observer() first"
        return self._truth

    # ---- processes --------------------------------------------------------------------------------
    def _start(self, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        proc = self.children.start(name, argv)
        self.procs[name] = proc
        return proc

    def start_router(self, name: str = "router") -> int:
        """Start the router on this run's port; when it listens (wall ns)."""
        ready = self.settings.log_dir / f"{name}.ready"
        ready.unlink(missing_ok=True)
        self._start(name, ["router", "--listen", self.endpoint, "--ready-file", str(ready)])
        if not self.wait(ready.exists, 30.0):
            raise RuntimeError(f"{name} did not listen on {self.endpoint} within 30 s")
        return time.time_ns()

    def start_edge(self, name: str, *, edge_id: str, standby: bool = False) -> None:
        s = self.settings
        argv = ["edge", "--scenario", str(s.scenario_file), "--fleet", s.fleet, "--seed", str(s.seed)]
        argv += ["--connect", self.endpoint, "--edge-id", edge_id, "--lease-s", f"{s.route_lease_s:g}"]
        argv += ["--metrics-json", str(s.log_dir / f"{name}-metrics.json")]
        if standby:
            argv.append("--standby")
        if "--state" in self.flags:  # durable state: a restarted edge resumes from its predecessor's file
            argv += ["--state", str(s.log_dir / f"state-{edge_id}.bin")]
        self._start(name, argv)

    def start_robots(self) -> None:
        s = self.settings
        for k, rid in enumerate(self.robot_ids):
            emu = LinkEmulator(upstream=("127.0.0.1", self.port))
            link = f"tcp/127.0.0.1:{emu.start()}"
            self.emulators[rid] = emu
            argv = ["robot", "--scenario", str(s.scenario_file), "--fleet", s.fleet, "--connect", link]
            argv += ["--id", rid, "--seed", str(s.seed + k), "--link-lease-s", f"{s.link_lease_s:g}"]
            self.robot_proc[rid] = f"robot-{rid}"
            self._start(f"robot-{rid}", argv)

    def _signal(self, name: str, sig: int) -> None:
        proc = self.procs[name]
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        if sig == signal.SIGKILL:
            self.expected_dead.add(proc.pid)
            proc.wait(timeout=10)
        elif sig == signal.SIGSTOP:
            self.frozen.add(proc.pid)
        elif sig == signal.SIGCONT:
            self.frozen.discard(proc.pid)

    def kill_edge(self, name: str) -> None:
        self._signal(name, signal.SIGKILL)

    def kill_router(self) -> None:
        self._signal("router", signal.SIGKILL)

    def signal_robot(self, robot_id: str, sig: int) -> None:
        self._signal(self.robot_proc[robot_id], sig)

    def robot_alive(self, robot_id: str) -> bool:
        return self.procs[self.robot_proc[robot_id]].poll() is None

    def failed(self) -> list[str]:
        return [
            f"{n} (exit {p.returncode})"
            for n, p in self.children.procs
            if p.poll() is not None and p.returncode and p.pid not in self.expected_dead
        ]

    def _note_exits(self) -> None:
        """Record every process that exited (with any status) and was not killed on purpose."""
        for name, proc in self.children.procs:
            if name not in self.crashed and proc.poll() is not None and proc.pid not in self.expected_dead:
                self.crashed[name] = (proc.returncode, time.time_ns())
                log.warning("%s exited (status %s) during the run", name, proc.returncode)

    # ---- observation ------------------------------------------------------------------------------
    def connect_observer(self) -> None:
        self.transport = open_transport(ConnectionConfig(mode="client", connect=(self.endpoint,)))
        self.monitor = FleetMonitor(self.transport, self.settings.fleet, self.scenario, self.robot_ids)
        radius = {r.robot_id: r.radius_m for r in self.scenario.robots}
        self._truth = GroundTruth(self.monitor, radius)
        for key in (self.keys.alive_robots(), self.keys.alive_edges()):
            self.monitor.handles.append(self.transport.watch_presence(key, self._presence))

    def poll(self) -> None:
        if self.monitor is not None:
            self.monitor.poll()
        for ev in self._presence.drain():
            kind, ident = ev.key.rsplit("/", 2)[-2:]
            self.presence.append((ev.received_ns, kind, ident, ev.alive))
        if self.tolerate_exits:
            self._note_exits()
        elif dead := self.failed():
            raise RuntimeError(f"a process exited early: {', '.join(dead)} (logs in {self.settings.log_dir})")

    def sleep(self, duration_s: float) -> None:
        """Wait `duration_s`, observing meanwhile."""
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.poll()
            time.sleep(min(POLL_S, max(0.0, end - time.monotonic())))

    def wait(self, cond: Any, timeout_s: float) -> bool:
        """Observe until `cond()` is true (True) or `timeout_s` passes (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            if cond():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(POLL_S)

    def presence_change_ns(self, kind: str, ident: str, alive: bool, since_ns: int) -> int | None:
        """When the observer first saw `kind`/`ident`'s token turn `alive` after `since_ns`."""
        return next(
            (t for t, k, i, a in self.presence if k == kind and i == ident and a == alive and t >= since_ns),
            None,
        )

    def metrics(self, *, timeout_s: float = 0.5) -> dict[str, Any] | None:
        """The active edge's metrics snapshot (of several repliers, the highest term not in standby)."""
        if self.transport is None:
            return None
        try:
            replies = self.transport.query(self.keys.metrics(), timeout_s=timeout_s)
        except Exception as err:  # zenoh's own errors while the router is away: no answer
            log.debug("metrics query failed: %s", err)
            return None
        snaps = []
        for r in replies:
            with contextlib.suppress(msgspec.DecodeError):
                snap = msgspec.msgpack.decode(r.payload)
                if isinstance(snap, dict) and isinstance(snap.get("fleet"), dict):
                    snaps.append(snap)
        if not snaps:
            return None

        def rank(snap: dict[str, Any]) -> tuple[bool, int]:
            edge = snap.get("edge") or {}
            standby = edge.get("role") == "standby" or bool(edge.get("standby"))
            return (not standby, int(edge.get("term", 0)))

        return max(snaps, key=rank)

    def wait_edge_alive(self, robot_id: str, *, alive: bool, timeout_s: float) -> int | None:
        """Poll the edge's metrics until its registry lists `robot_id` as `alive` (or not); the stamp of
        the first snapshot that does (wall ns, at most a metrics period late), None on timeout."""
        found: list[int] = []

        def check() -> bool:
            snap = self.metrics(timeout_s=0.3)
            if snap is not None and (robot_id in snap["fleet"].get("alive", [])) == alive:
                found.append(int(snap.get("stamp_ns", time.time_ns())))
                return True
            return False

        self.wait(check, timeout_s)
        return found[0] if found else None

    def active_term(self) -> int | None:
        """The highest route term seen so far: the active edge's."""
        return self.truth.last_term()

    def mark_fault(self) -> int:
        """Note the fault's start (wall ns) and the sightings published by then."""
        self.poll()
        assert self.monitor is not None
        self.sightings_at_fault = dict(self.monitor.sightings_max_seq)
        self.fault_ns = time.time_ns()
        return self.fault_ns

    # ---- teardown ---------------------------------------------------------------------------------
    def close(self) -> dict[str, int | None]:
        for closer in self.closers:
            try:
                closer()
            except Exception as err:  # a session of a fault's own: its close must not stop the teardown
                log.warning("closing: %s", err)
        if self.monitor is not None:
            with contextlib.suppress(Exception):
                self.monitor.close()
        if self.transport is not None:
            with contextlib.suppress(Exception):
                self.transport.close()
        for pid in list(self.frozen):  # a stopped process cannot act on SIGINT
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGCONT)
        # robots and edges first, the router last: an edge whose router vanished while it closes hangs
        others = [p for n, p in self.children.procs if not n.startswith("router") and p.poll() is None]
        for proc in others:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + 8.0
        for proc in others:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        codes = self.children.stop()  # the router, and SIGKILL for whatever did not stop
        for emu in self.emulators.values():
            emu.stop()
        return codes


# ---- one run ----------------------------------------------------------------------------------------


def run_chaos(settings: ChaosSettings) -> dict[str, Any]:
    """Run `settings.scenario`; returns the findings (module docstring). Raises nothing the fleet does:
    a run that could not happen has "error" set. Every process and emulator is stopped before it returns."""
    fault = FAULTS[settings.scenario]()
    result: dict[str, Any] = {
        "scenario": fault.name,
        "robots": settings.robots,
        "recovery_s": None,
        "recovered": False,
        "collisions": None,
        "lease_overruns": None,
        "sightings_lost": None,
        "recovery_definition": fault.recovery,
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(settings).items()},
        "log_dir": str(settings.log_dir),
    }
    if fault.needs_standby and "--standby" not in edge_flags():
        result["error"] = "unavailable: `edgefleet edge --standby` does not exist in this build"
        result["unavailable"] = True
        return result
    scenario = load_scenario(settings.scenario_file)
    if settings.robots > len(scenario.robots):
        result["error"] = (
            f"--robots {settings.robots}: the scenario defines {len(scenario.robots)} start poses, and every "
            "robot runs in its own process, which can only take its start from the scenario"
        )
        return result
    rig = ChaosRig(settings, scenario)
    t_start = time.time_ns()
    try:
        _run(rig, fault, result, t_start)
    except (RuntimeError, OSError, TimeoutError) as err:
        result["error"] = str(err)
        log.error("%s", err)
    finally:
        result["exit_codes"] = rig.close()
    return result


def _run(rig: ChaosRig, fault: Fault, result: dict[str, Any], t_start: int) -> None:
    s = rig.settings
    rig.tolerate_exits = fault.tolerates_exits
    rig.start_router()
    rig.start_edge("edge", edge_id="edge-1")
    rig.connect_observer()
    # robots start once the edge serves: it must hear every sighting from the first one
    if not rig.wait(lambda: rig.metrics() is not None, s.startup_timeout_s):
        raise RuntimeError(f"the edge did not serve metrics within {s.startup_timeout_s:.0f} s")
    fault.prepare(rig)
    rig.start_robots()
    truth = rig.truth
    if not rig.wait(
        lambda: all(truth.healthy(r, since_ns=t_start, min_term=None) for r in rig.robot_ids),
        s.startup_timeout_s,
    ):
        raise RuntimeError(f"not every robot drove a route within {s.startup_timeout_s:.0f} s")
    t_ready = time.time_ns()
    rig.sleep(s.settle_s)

    window = fault.inject(rig)
    healthy_at: dict[str, int] = {}

    def recovered() -> bool:
        now = time.time_ns()
        for rid in window.robots:
            if rid not in healthy_at and truth.healthy(rid, since_ns=window.end_ns, min_term=window.min_term):
                healthy_at[rid] = now
        return len(healthy_at) == len(window.robots)

    ok = rig.wait(recovered, s.recovery_timeout_s)
    t_recovered = time.time_ns() if ok else None
    result.update(details := {"fault": window.details})
    details["fault"].update(fault.after(rig, window))
    end = max(t_ready + int(s.duration_s * 1e9), (t_recovered or 0) + 2_000_000_000)
    rig.sleep(max(0.0, (end - time.time_ns()) / 1e9))
    result.update(fault.finish(rig, window))

    sightings = _sightings(rig, fault, window)
    assert rig.monitor is not None
    result.update(
        recovered=ok,
        recovery_s=None if t_recovered is None else round((t_recovered - window.end_ns) / 1e9, 3),
        recovery_per_robot_s={r: round((t - window.end_ns) / 1e9, 3) for r, t in sorted(healthy_at.items())},
        collisions=truth.collisions_robot + truth.collisions_obstacle(),
        collisions_robot=truth.collisions_robot,
        collisions_obstacle=truth.collisions_obstacle(),
        min_robot_separation_m=None
        if math.isinf(truth.min_separation_m)
        else round(truth.min_separation_m, 3),
        lease_overruns=len(truth.overruns),
        lease_overrun_events=truth.overruns,
        timings_s={
            "startup": round((t_ready - t_start) / 1e9, 3),
            "fault_start": round((window.start_ns - t_ready) / 1e9, 3),
            "fault_end": round((window.end_ns - t_ready) / 1e9, 3),
            "recovered": None if t_recovered is None else round((t_recovered - t_ready) / 1e9, 3),
            "observed": round((time.time_ns() - t_ready) / 1e9, 3),
        },
        goals_reached=sum(st.goals_reached for st in rig.monitor.status.values()),
        distance_m=round(sum(st.distance_m for st in rig.monitor.status.values()), 2),
        **sightings,
    )
    result["problems"] = problems = fault.problems(result, s)
    result["ok"] = not problems


def _edge_sightings(snap: dict[str, Any], rid: str, *, after_seq: int, up_to_seq: int) -> tuple[int, str]:
    """How many of `rid`'s sightings with seq in (`after_seq`, `up_to_seq`] the edge holds, and from
    which counters: its sightings ledger's row (`sightings` → robot: floor, highest seq, gaps; what a
    restarted edge resumed from its state file counts as held, and what it gave up does not) where the
    edge has one, else the sightings messages it received (all of them: exact only for `after_seq` 0)."""
    row = (snap.get("sightings") or {}).get(rid)
    if isinstance(row, dict) and isinstance(row.get("floor"), int):
        held = held_after(row, after_seq, up_to_seq) - int(row.get("lost", 0))
        return max(0, held), "held"
    traffic = ((snap.get("robots") or {}).get(rid) or {}).get("traffic") or {}
    messages = (traffic.get("sightings") or {}).get("messages")
    return (int(messages) if messages is not None else 0), "received"


def _sightings(rig: ChaosRig, fault: Fault, window: FaultWindow) -> dict[str, Any]:
    """Freeze the robots so that nothing is in flight, then compare each robot's published sightings
    (the highest seq the observer saw: seqs count every sighting the robot sent, seen or not) with what
    the edge that is active now integrated. A restarted or standby edge is held to the sightings published
    from the fault on; an edge that ran throughout to all of them."""
    assert rig.monitor is not None

    def no_gaps() -> bool:  # the edge's repairs need the robots running: their caches answer them
        snap = rig.metrics(timeout_s=0.3)
        rows = (snap or {}).get("sightings") or {}
        return snap is not None and all(
            int(row.get("missing", 0)) == 0 for row in rows.values() if isinstance(row, dict)
        )

    t_settle = time.time_ns()
    settled = rig.wait(no_gaps, SIGHTINGS_SETTLE_S)
    settle_s = round((time.time_ns() - t_settle) / 1e9, 3)
    live = [r for r in rig.robot_ids if rig.robot_alive(r)]
    for rid in live:
        rig.signal_robot(rid, signal.SIGSTOP)
        rig.truth.robots[rid].parked = True
    t_frozen = time.time_ns()
    rig.sleep(0.5)
    snap: dict[str, Any] | None = None

    def fresh() -> bool:
        nonlocal snap
        snap = rig.metrics()
        return snap is not None and int(snap.get("stamp_ns", 0)) > t_frozen + 300_000_000

    rig.wait(fresh, 4.0)
    for rid in live:
        rig.signal_robot(rid, signal.SIGCONT)
        rig.truth.robots[rid].parked = False
    new_edge = fault.name in ("edge-kill", "edge-kill-standby")
    per_robot: dict[str, Any] = {}
    lost_total, methods = 0, set()
    published_now = rig.monitor.sightings_max_seq
    for rid in rig.robot_ids:
        base = rig.sightings_at_fault.get(rid, 0) if new_edge else 0
        published = published_now.get(rid, 0) - base
        entry: dict[str, Any] = {
            "published": published,
            "published_before_fault": rig.sightings_at_fault.get(rid, 0),
            "seen_by_observer": rig.monitor.sightings_seen.get(rid, 0),
        }
        if snap is not None:
            held, method = _edge_sightings(snap, rid, after_seq=base, up_to_seq=published_now.get(rid, 0))
            methods.add(method)
            entry["held"] = held
            entry["lost"] = max(0, published - held)
            if isinstance(edge := (snap.get("sightings") or {}).get(rid), dict):
                entry["edge"] = edge
            lost_total += entry["lost"]
        per_robot[rid] = entry
    out: dict[str, Any] = {
        "sightings": per_robot,
        "sightings_settle_s": settle_s if settled else None,
        "sightings_counted_from": "the edge restarted or failed over: sightings from the fault on"
        if new_edge
        else "the same edge throughout: every sighting of the run",
    }
    if snap is None:
        out["sightings_note"] = "the edge did not answer after the robots froze: nothing to compare with"
    elif methods == {"held"}:
        out["sightings_lost"] = lost_total
    else:
        out["sightings_lost_measured"] = lost_total
        out["sightings_note"] = (
            "the edge's metrics have no sightings ledger rows (sightings/<robot>/floor) yet: "
            "sightings_lost stays null; sightings_lost_measured compares the robots' published seqs with "
            "the sightings messages the active edge received"
        )
        if "sightings" in snap:
            out["edge_sightings"] = snap["sightings"]
    return out


def run(args: argparse.Namespace) -> int:
    if args.duration_s is None:
        args.duration_s = FAULTS[args.scenario].default_duration_s
    problems = [
        name
        for name, v in (
            ("--robots", args.robots >= 1),
            ("--duration", math.isfinite(args.duration_s) and args.duration_s > 0),
            ("--fault-s", math.isfinite(args.fault_s) and args.fault_s > 0),
            ("--link-lease-s", math.isfinite(args.link_lease_s) and args.link_lease_s > 0),
            ("--route-lease-s", math.isfinite(args.route_lease_s) and args.route_lease_s > 0),
        )
        if not v
    ]
    if problems:
        log.error("invalid %s", ", ".join(problems))
        return 2
    try:
        load_scenario(args.scenario_file)
    except (OSError, MapFormatError) as err:
        log.error("cannot load scenario: %s", err)
        return 2
    settings = ChaosSettings(
        scenario=args.scenario,
        robots=args.robots,
        duration_s=args.duration_s,
        seed=args.seed,
        scenario_file=args.scenario_file,
        fleet=args.fleet,
        settle_s=args.settle_s,
        fault_s=args.fault_s,
        link_lease_s=args.link_lease_s,
        route_lease_s=args.route_lease_s,
        recovery_timeout_s=args.recovery_timeout_s,
        startup_timeout_s=args.startup_timeout_s,
        **({"log_dir": args.log_dir} if args.log_dir is not None else {}),
    )
    init_logging()
    # explicit for SIGINT too: a process started in the background inherits SIGINT ignored
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    # the emulators' "cannot reach upstream" while the router restarts or stops is expected here
    logging.getLogger("shared.linkemu").setLevel(logging.ERROR)
    try:
        result = run_chaos(settings)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2, default=str) + "\n")
    print(format_result(result))
    if result.get("unavailable"):
        return EXIT_UNAVAILABLE
    return 1 if "error" in result else 0


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def format_result(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"chaos {r['scenario']}: could not run: {r['error']}"
    verdict = "ok" if r["ok"] else "; ".join(r["problems"])
    if "poisoned_cells" in r:  # hostile-peer
        age = r["genuine_pose_age_p99_s"]
        return (
            f"chaos {r['scenario']}: {r['robots']} robots, {r['attack_messages']} hostile messages, crashed "
            f"{r['crashed_processes']}, poisoned cells {r['poisoned_cells']}, genuine pose age p99 "
            f"{'n/a' if age is None else f'{age:.3f} s'}, rejected {sum(r['rejected_by_reason'].values())}, "
            f"collisions {r['collisions']}, goals {r['goals_reached']} -> {verdict}"
        )
    lost = r["sightings_lost"]
    if lost is None:
        lost = f"n/a (measured {r.get('sightings_lost_measured')})"
    return (
        f"chaos {r['scenario']}: {r['robots']} robots, recovery {r['recovery_s']} s, collisions "
        f"{r['collisions']}, lease overruns {r['lease_overruns']}, sightings lost {lost}"
        f" -> {verdict}"
    )


__all__ = ["SCENARIOS", "ChaosRig", "ChaosSettings", "run_chaos"]
