"""One run of `edgefleet measure`'s sweep (`measure_run`): a Zenoh router on a free port, one link
emulator per robot process (in this process's threads: their counters are the robots' true wire bytes
each way), the edge server (and in central mode `edgefleet central`) connected directly to the router,
the robots through their emulators, and an observer session connected directly. Once every robot drives
its first route it measures for the run's duration and stops everything; the raw run it returns is
described in edgefleet.measure_report. Imported only when a sweep runs (zenoh, the link emulators).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edgefleet.measure_recording import RunRecording
from edgefleet.monitor import FleetMonitor
from edgefleet.procs import Children, free_port
from shared.host import freeze_startup_heap
from shared.keys import Keys
from shared.linkemu import LinkEmulator, LinkProfile
from shared.procstat import loop_overruns, loop_summary, tree_cpu_delta_s, tree_cpu_s
from shared.transport import ConnectionConfig, Inbox, Received, open_transport

log = logging.getLogger(__name__)

POLL_S = 0.05

Emulators = list[tuple[list[str], LinkEmulator]]
"""The run's link emulators, each with the robots of the process behind it."""


@dataclass(frozen=True)
class RunSettings:
    """One run of the sweep."""

    mode: str
    delay_ms: float
    jitter_ms: float
    bandwidth_kbps: float | None
    scenario: Path
    fleet: str
    robot_ids: tuple[str, ...]
    robots_per_process: int
    duration_s: float
    seed: int
    startup_timeout_s: float
    log_dir: Path
    others_from: str = "edge"  # `edgefleet robot --others-from`
    robot_nice: int = 0  # the robot processes' `nice` (the simulated robots yield the cores to the rest)


def measure_run(settings: RunSettings, scenario: Any, *, progress: Any = None) -> dict[str, Any]:
    """Start the fleet of one run, measure it for `settings.duration_s`, stop it; returns the raw run
    (edgefleet.measure_report). Every process and emulator is stopped before this returns or raises."""
    s = settings
    s.log_dir.mkdir(parents=True, exist_ok=True)
    children = Children(log_dir=s.log_dir)
    metrics_file = s.log_dir / "edge-metrics.json"
    emulators: Emulators = []
    transport = None
    handles: list[Any] = []  # closed before the session: the monitor and the subscription
    ids = list(s.robot_ids)
    recording = RunRecording(ids)
    inbox: Inbox[Received] = Inbox(maxlen=200_000)
    raw = _raw_header(s)
    try:
        endpoint, port = _start_router(children, s)
        _start_edge(children, s, endpoint, metrics_file)
        _start_robots(children, s, port, emulators)
        transport = open_transport(ConnectionConfig(mode="client", connect=(endpoint,)))
        monitor = FleetMonitor(transport, s.fleet, scenario, ids)
        handles.append(monitor)
        handles.append(transport.subscribe(f"{Keys(s.fleet).prefix}/robot/*/*", inbox))

        def poll() -> bool:
            monitor.poll()
            for sample in inbox.drain():
                recording.add(sample.key, sample.payload, sample.received_ns)
            return recording.ready()

        raw["ready"] = _wait(poll, s.startup_timeout_s, "every robot's first route", children)
        if not raw["ready"]:
            log.warning(
                "%s %g ms: not every robot had a route after %.0f s (poses %s, routes %s); measuring anyway",
                s.mode,
                s.delay_ms,
                s.startup_timeout_s,
                sorted(recording.seen_pose),
                sorted(recording.seen_downlink),
            )
        poll()
        _measure_window(s, raw, children, emulators, recording, poll, progress)
        raw["edge_metrics"] = monitor.query_metrics()
        raw["monitor"] = monitor.summary(duration_s=raw["window_s"])
        raw["undecodable"] = recording.undecodable
        raw.update(recording.raw())
    finally:
        for handle in reversed(handles):
            handle.close()
        if transport is not None:
            transport.close()
        raw["exit_codes"] = children.stop()
        for _, emu in emulators:
            emu.stop()
        raw["robot_loops"] = _robot_loops(children, s.log_dir)
    if not raw.get("edge_metrics") and metrics_file.exists():  # the edge did not answer: its last word
        raw["edge_metrics"] = json.loads(metrics_file.read_text())
    return raw


def _raw_header(s: RunSettings) -> dict[str, Any]:
    """The raw run before anything was measured: its settings, not ready, an empty window."""
    return {
        "mode": s.mode,
        "delay_ms": s.delay_ms,
        "jitter_ms": s.jitter_ms,
        "bandwidth_kbps": s.bandwidth_kbps,
        "robots": list(s.robot_ids),
        "robots_per_process": s.robots_per_process,
        "ready": False,
        "window_s": 0.0,
        "wire": [],
        "log_dir": str(s.log_dir),
    }


def _start_router(children: Children, s: RunSettings) -> tuple[str, int]:
    """The router on a free port, listening; its endpoint and port."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ready_file = s.log_dir / "router.ready"
    ready_file.unlink(missing_ok=True)
    children.start("router", ["router", "--listen", endpoint, "--ready-file", str(ready_file)])
    if not _wait(ready_file.exists, 30.0, "the router to listen", children):
        raise RuntimeError(f"the router did not listen on {endpoint} within 30 s (logs in {s.log_dir})")
    return endpoint, port


def _start_edge(children: Children, s: RunSettings, endpoint: str, metrics_file: Path) -> None:
    """The edge server (and in central mode the central controller), straight on the router."""
    common = ["--scenario", str(s.scenario), "--fleet", s.fleet]
    edge_argv = ["edge", *common, "--seed", str(s.seed), "--connect", endpoint]
    children.start("edge", [*edge_argv, "--metrics-json", str(metrics_file)])
    if s.mode == "central":
        children.start("central", ["central", *common, "--connect", endpoint])


def _start_robots(children: Children, s: RunSettings, port: int, emulators: Emulators) -> None:
    """The robot processes, `s.robots_per_process` robots each, each behind its own link emulator
    (appended to `emulators` as it starts, so the caller stops every one that did)."""
    ids = list(s.robot_ids)
    for k in range(0, len(ids), s.robots_per_process):
        group = ids[k : k + s.robots_per_process]
        profile = LinkProfile(
            delay_ms=s.delay_ms, jitter_ms=s.jitter_ms, bandwidth_kbps=s.bandwidth_kbps, seed=s.seed + k
        )
        emu = LinkEmulator(upstream=("127.0.0.1", port), profile=profile)
        link = f"tcp/127.0.0.1:{emu.start()}"
        emulators.append((group, emu))
        name, argv = _robot_argv(s, ids, k, group, link)
        children.start(name, argv, nice=s.robot_nice)


def _robot_argv(s: RunSettings, ids: list[str], k: int, group: list[str], link: str) -> tuple[str, list[str]]:
    """The name and `edgefleet robot` arguments of the process of `group` (from index `k` of `ids`)."""
    common = ["--scenario", str(s.scenario), "--fleet", s.fleet]
    argv = ["robot", *common, "--connect", link, "--seed", str(s.seed + k), "--others-from", s.others_from]
    whole = len(group) == len(ids)
    if whole:
        argv += ["--count", str(len(ids))]
    else:  # their start cells follow from their ids (robot_agent.fleet.starts_by_id), as with `--count`
        argv += [a for r in group for a in ("--id", r)]
    if s.mode == "central":
        argv += ["--control", "central"]
    return "robot-" + ("all" if whole else "-".join(group)), argv


def _measure_window(
    s: RunSettings,
    raw: dict[str, Any],
    children: Children,
    emulators: Emulators,
    recording: RunRecording,
    poll: Callable[[], bool],
    progress: Any,
) -> None:
    """Record `s.duration_s` seconds (or until a process dies) into `raw`: the window, the wire bytes
    each emulator carried, the cores each process took and the machine's load meanwhile."""
    freeze_startup_heap()  # this process carries the links (its emulators): no long collections
    recording.start_window()
    wire0 = [emu.stats() for _, emu in emulators]
    # what each process (with its descendants: the edge's planner worker) and this observer, which
    # carries the link emulators, take of the cores, and the machine's load: the run's context
    cpu0 = {name: tree_cpu_s(proc.pid) for name, proc in children.procs}
    observer0, load0 = time.process_time(), os.getloadavg()[0]
    t0 = last = time.monotonic()
    while (now := time.monotonic()) - t0 < s.duration_s:
        poll()
        if progress is not None:
            progress.update(now - last)
        last = now
        if dead := children.failed():
            log.error(
                "%s %g ms: a process exited early: %s (logs in %s)", s.mode, s.delay_ms, dead, s.log_dir
            )
            raw["failed"] = dead
            break
        time.sleep(POLL_S)
    poll()
    wire1 = [emu.stats() for _, emu in emulators]
    raw["window_s"] = time.monotonic() - t0
    raw["cpu_s"] = {
        name: tree_cpu_delta_s(cpu0.get(name, {}), tree_cpu_s(proc.pid)) for name, proc in children.procs
    }
    raw["cpu_s"]["observer"] = time.process_time() - observer0
    raw["load_avg_1min"] = (load0 + os.getloadavg()[0]) / 2
    if progress is not None:
        progress.update(max(0.0, s.duration_s - (last - t0)))
    raw["wire"] = [
        {
            "robots": group,
            "bytes_up": after["bytes_up"] - before["bytes_up"],
            "bytes_down": after["bytes_down"] - before["bytes_down"],
        }
        for (group, _), before, after in zip(emulators, wire0, wire1, strict=True)
    ]


def _robot_loops(children: Children, log_dir: Path) -> dict[str, dict[str, Any]]:
    """Each robot process's control loop over its life (its log's summary)."""
    loops = {}
    for name, _ in children.procs:
        path = log_dir / f"{name}.log"
        if name.startswith("robot") and path.exists():
            text = path.read_text(errors="replace")
            summary = loop_summary(text)
            loops[name] = {
                "overruns": loop_overruns(text),
                "rounds": summary.rounds if summary else None,
                "tick_cpu_ms": summary.tick_cpu_ms if summary else None,
            }
    return loops


def _wait(cond: Any, timeout_s: float, what: str, children: Any) -> bool:
    """Poll `cond` until true (True) or `timeout_s` passes (False); raises RuntimeError if a child died."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        if dead := children.failed():
            raise RuntimeError(
                f"waiting for {what}: a process exited early: {dead} (logs in {children.log_dir})"
            )
        time.sleep(POLL_S)
    return bool(cond())


__all__ = ["RunSettings", "measure_run"]
