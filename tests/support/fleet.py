"""End-to-end test harness: a Zenoh router, an edge server and robot agents as real `edgefleet` processes
on a free loopback port, plus the test's own Zenoh client sessions.

Every process runs in its own process group with its log in the test's directory; `Fleet.close` closes
every session, then stops every group with SIGINT and, after a grace period, SIGKILL, so nothing is left
behind even when a test fails. Waiting helpers poll with a deadline and name what they waited for.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import msgpack

from edgefleet.procs import child_env, free_port, signal_group
from shared.keys import Keys
from shared.transport import ConnectionConfig, ZenohTransport, open_transport
from tests.support.paths import DATA, ROOT

CROSSING = DATA / "crossing.toml"
FLEET = "demo"
KEYS = Keys(FLEET)
STARTUP_S = 60.0  # a cold process imports torch and zenoh: on a loaded 2-core machine that takes a while
STOP_GRACE_S = 10.0

T = TypeVar("T")


def wait_for(cond: Callable[[], T | None], timeout_s: float, what: str, *, period_s: float = 0.05) -> T:
    """Poll `cond` until it returns something truthy (returned) or `timeout_s` passes (AssertionError)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(period_s)


def pids_with_arg(text: str) -> list[int]:
    """Pids of the live processes (not zombies) whose command line contains `text` (a /proc scan)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:  # gone meanwhile
            continue
        if text in cmdline and state != "Z":
            out.append(int(entry.name))
    return out


@dataclass
class Proc:
    """One `edgefleet` child process and its log file."""

    name: str
    argv: list[str]
    popen: subprocess.Popen[bytes]
    log_path: Path
    ready_path: Path | None = None  # a held process (`Fleet.start_robots(held=True)`): its preload is done

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_tail(self, n_chars: int = 3000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n_chars:]
        except OSError:
            return ""

    def release(self, timeout_s: float = STARTUP_S) -> None:
        """Let a held process start: wait until its imports are done, then send it the go line."""
        assert self.ready_path is not None and self.popen.stdin is not None, f"{self.name} is not held"
        ready = self.ready_path
        wait_for(lambda: ready.exists() or not self.alive(), timeout_s, f"{self.name}'s imports")
        assert self.alive(), f"{self.name} exited while held:\n{self.log_tail()}"
        self.popen.stdin.write(b"go\n")
        self.popen.stdin.close()


# What a held robot process imports before it waits (see tests/held_start.py).
ROBOT_PRELOAD = ",".join(
    (
        "zenoh",
        "numpy",
        "skfuzzy",
        "robot_agent.agent",
        "robot_agent.fleet",
        "shared.transport",
        "shared.maps.scenario",
    )
)


def stop_process(popen: subprocess.Popen[bytes], *, grace_s: float = STOP_GRACE_S) -> int | None:
    """SIGINT the process group, SIGKILL it after `grace_s`; returns the exit code."""
    if popen.poll() is None:
        signal_group(popen, signal.SIGINT)
        with contextlib.suppress(subprocess.TimeoutExpired):
            popen.wait(timeout=grace_s)
    signal_group(popen, signal.SIGKILL)  # also reaps any grandchild left in the group
    with contextlib.suppress(subprocess.TimeoutExpired):
        popen.wait(timeout=10)
    return popen.returncode


@dataclass
class Fleet:
    """Router, edge and robots of one test on `endpoint`; logs under `log_dir`. Use `close()` (the fixture
    does) to stop them all."""

    log_dir: Path
    port: int = field(default_factory=free_port)
    procs: list[Proc] = field(default_factory=list)
    sessions: list[ZenohTransport] = field(default_factory=list)

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    # ---- processes --------------------------------------------------------------------------------
    def spawn(self, name: str, *args: str, preload: str | None = None) -> Proc:
        """Start `python -m edgefleet ARGS` in its own process group, output to `<log_dir>/<name>.log`.
        With `preload` (comma-separated modules) the process is held: it imports them and waits for
        `Proc.release()` before it runs (tests/held_start.py)."""
        log_path = self.log_dir / f"{name}.log"
        k = 1
        while log_path.exists():  # a restarted process keeps the earlier log
            k += 1
            log_path = self.log_dir / f"{name}-{k}.log"
        ready_path = None
        if preload is None:
            argv = [sys.executable, "-m", "edgefleet", *args]
        else:
            ready_path = log_path.with_suffix(".ready")
            argv = [sys.executable, "-m", "tests.support.held_start", str(ready_path), preload, "--", *args]
        env = child_env()
        with open(log_path, "wb") as out:
            popen = subprocess.Popen(
                argv,
                cwd=ROOT,
                stdin=None if preload is None else subprocess.PIPE,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env=env,
            )
        proc = Proc(name, argv, popen, log_path, ready_path)
        self.procs.append(proc)
        return proc

    def start_router(self) -> Proc:
        """The router, waited for until it listens."""
        ready = self.log_dir / "router.ready"
        proc = self.spawn("router", "router", "--listen", self.endpoint, "--ready-file", str(ready))
        wait_for(lambda: ready.exists() or not proc.alive(), STARTUP_S, "the router to listen")
        assert proc.alive(), proc.log_tail()
        return proc

    def start_edge(self, *args: str, scenario: Path = CROSSING, name: str = "edge") -> Proc:
        """An edge server (not waited for: see `wait_edge`)."""
        return self.spawn(name, "edge", "--scenario", str(scenario), "--connect", self.endpoint, *args)

    def start_robots(
        self, *ids: str, scenario: Path = CROSSING, args: tuple[str, ...] = (), held: bool = False
    ) -> Proc:
        """One robot process running the agents `ids` (not waited for: see `wait_poses`). `held`: it only
        imports, and starts at `Proc.release()`."""
        id_args = [a for rid in ids for a in ("--id", rid)]
        return self.spawn(
            "robot-" + "-".join(ids),
            "robot",
            "--scenario",
            str(scenario),
            "--connect",
            self.endpoint,
            *id_args,
            *args,
            preload=ROBOT_PRELOAD if held else None,
        )

    def kill(self, proc: Proc, sig: int = signal.SIGKILL) -> None:
        """Send `sig` to `proc`'s process group and, for SIGKILL, reap it."""
        signal_group(proc.popen, sig)
        if sig == signal.SIGKILL:
            proc.popen.wait(timeout=10)

    def check_alive(self, *procs: Proc) -> None:
        """Assert the processes (default: all started and not killed by the test) are running."""
        for proc in procs or self.procs:
            assert proc.alive(), f"{proc.name} exited with {proc.popen.returncode}:\n{proc.log_tail()}"

    # ---- the test's own sessions ------------------------------------------------------------------
    def session(self) -> ZenohTransport:
        """A client session on the router, closed by `close()`."""
        transport = open_transport(ConnectionConfig(mode="client", connect=(self.endpoint,)))
        self.sessions.append(transport)
        return transport

    def metrics(self, transport: ZenohTransport, *, timeout_s: float = 2.0) -> dict[str, Any] | None:
        """The edge's metrics snapshot (a plain dict), or None when no edge answers or it has none yet."""
        replies = transport.query(KEYS.metrics(), timeout_s=timeout_s)
        for reply in replies:
            snap = msgpack.unpackb(reply.payload, raw=False, strict_map_key=False)
            if isinstance(snap, dict) and "fleet" in snap:
                return snap
        return None

    def wait_edge(self, transport: ZenohTransport, *, alive: tuple[str, ...] = ()) -> dict[str, Any]:
        """Wait until the edge serves metrics that list every robot in `alive`; returns the snapshot."""

        def ready() -> dict[str, Any] | None:
            self.check_alive()
            snap = self.metrics(transport)
            if snap is not None and set(alive) <= set(snap["fleet"]["alive"]):
                return snap
            return None

        return wait_for(ready, STARTUP_S, f"the edge's metrics listing {list(alive)} alive", period_s=0.3)

    # ---- teardown ---------------------------------------------------------------------------------
    def close(self) -> None:
        """Close every session, then stop every process in reverse start order, one after the other, so
        the router goes last (an edge whose router vanished mid-put can take seconds to close)."""
        for transport in reversed(self.sessions):
            with contextlib.suppress(Exception):
                transport.close()
        self.sessions.clear()
        for proc in reversed(self.procs):
            stop_process(proc.popen)
            if proc.popen.stdin is not None:
                with contextlib.suppress(OSError):
                    proc.popen.stdin.close()

    def logs(self) -> str:
        """The tail of every process's log, for failure messages."""
        return "\n".join(f"--- {p.name} ({p.log_path})\n{p.log_tail(1500)}" for p in self.procs)


@contextlib.contextmanager
def running_fleet(log_dir: Path) -> Iterator[Fleet]:
    """A `Fleet` that is closed on exit, whatever happens inside."""
    fleet = Fleet(log_dir)
    try:
        yield fleet
    finally:
        fleet.close()
