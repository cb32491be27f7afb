"""The rig of one `edgefleet chaos` run (`ChaosRig`): a Zenoh router on a free port, the edge server (and
a standby edge where the scenario needs one), every robot in its own process behind its own link emulator
(shared.linkemu), and an observer session (FleetMonitor + edgefleet.chaos_truth.GroundTruth). The faults
(edgefleet.chaos_scenarios) act on it: kill, freeze and restart its processes, cut its links; it observes
meanwhile, and `close()` stops everything.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from edge_server import edge_cli
from edgefleet.chaos_truth import GroundTruth
from edgefleet.monitor import FleetMonitor
from edgefleet.procs import Children, free_port
from robot_agent.agent_cli import robot_ids
from shared.keys import Keys
from shared.linkemu import LinkEmulator
from shared.maps.scenario import Scenario
from shared.transport import ConnectionConfig, Inbox, PresenceEvent, ZenohTransport, open_transport

log = logging.getLogger("edgefleet.chaos")  # the rig's warnings read as the chaos command's, as always

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "warehouse-small.toml"
POLL_S = 0.05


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


__all__ = ["DEFAULT_SCENARIO", "ChaosRig", "ChaosSettings", "edge_flags"]
