"""The fleet's child processes: starting `edgefleet` commands as children, stopping them, free ports and
waiting for a listener. The demo, chaos, measure, the benchmarks and the tests run their fleets on it.

Every child is started in its own process group (a terminal Ctrl-C reaches only the parent) and stopped
with SIGINT, then SIGKILL after a grace period, so no process is left behind.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_port(port: int, timeout_s: float) -> bool:
    """Whether something listens on 127.0.0.1:`port` within `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


def signal_group(p: subprocess.Popen[bytes], sig: int) -> None:
    """Send `sig` to the process group of `p` (a child started here), if it is still there (and still
    its: a group id that another user's process took over refuses the signal)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, sig)


def child_env() -> dict[str, str]:
    """A child's environment: this one's, unbuffered output (its log is read while it runs), and no
    Rerun analytics."""
    return {**os.environ, "RERUN_ANALYTICS": "0", "PYTHONUNBUFFERED": "1"}


@dataclass
class Children:
    """A fleet's processes, stopped in reverse start order."""

    procs: list[tuple[str, subprocess.Popen[bytes]]] = field(default_factory=list)
    log_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="edgefleet-demo-")))

    def start(self, name: str, argv: list[str], *, nice: int = 0) -> subprocess.Popen[bytes]:
        """Start `edgefleet ARGV` as `name` (its output in `name`.log); `nice` > 0 lowers its CPU
        priority by that much from its first instruction (`nice -n`)."""
        out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed by the child's exit
        prefix = ["nice", "-n", str(nice)] if nice > 0 else []
        proc = subprocess.Popen(
            [*prefix, sys.executable, "-m", "edgefleet", *argv],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: a terminal Ctrl-C reaches only the parent
            env=child_env(),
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
                    signal_group(p, signal.SIGINT)
            deadline = time.monotonic() + grace_s
            for name, p in tier:
                try:
                    p.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop on SIGINT; killing it", name)
                    signal_group(p, signal.SIGKILL)
                    p.wait(timeout=5)
                codes[name] = p.returncode
        return codes


__all__ = ["Children", "child_env", "free_port", "signal_group", "wait_for_port"]
