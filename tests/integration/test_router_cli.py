"""`edgefleet router` as a real process: clients exchange samples through it, SIGINT stops it cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from edgefleet.router import DEFAULT_CONFIG_FILE
from shared.transport import ConnectionConfig, Inbox, Received, ZenohTransport, open_transport
from tests.support.fleet import free_port
from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(60)

START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 10.0


def start_router(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "RUST_LOG": "warn"}
    return subprocess.Popen(
        [sys.executable, "-m", "edgefleet", "router", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.communicate(timeout=STOP_TIMEOUT_S)


def wait_file(path: Path, proc: subprocess.Popen[str]) -> str:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if path.exists():
            return path.read_text()
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    pytest.fail(f"router never became ready (exit {proc.poll()})")


@pytest.fixture
def clients() -> Iterator[list[ZenohTransport]]:
    opened: list[ZenohTransport] = []
    try:
        yield opened
    finally:
        for t in opened:
            t.close()


def test_router_process_relays_samples_and_stops_on_sigint(
    tmp_path: Path, clients: list[ZenohTransport]
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ready = tmp_path / "router.ready"
    proc = start_router("--listen", endpoint, "--ready-file", str(ready))
    try:
        assert wait_file(ready, proc).split() == [endpoint]
        conn = ConnectionConfig(mode="client", connect=(endpoint,))
        a, b = open_transport(conn), open_transport(conn)
        clients.extend([a, b])
        inbox: Inbox[Received] = Inbox()
        b.subscribe("edgefleet/t/robot/*/pose", inbox)
        got = None
        deadline = time.monotonic() + 5.0
        while got is None and time.monotonic() < deadline:
            a.put("edgefleet/t/robot/r1/pose", b"hello")
            got = inbox.get(0.05)
        assert got is not None, "no sample through the router process"
        assert (got.key, got.payload) == ("edgefleet/t/robot/r1/pose", b"hello")
        # The router is the only link between the two clients: both see it as their router.
        assert len(a.session.info.routers_zid()) == 1

        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=STOP_TIMEOUT_S)
        assert proc.returncode == 0, err
        assert endpoint in err  # the endpoint is logged
        assert "router closed" in err
    finally:
        stop(proc)


def test_router_stops_on_sigterm(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ready = tmp_path / "router.ready"
    proc = start_router("--listen", endpoint, "--ready-file", str(ready))
    try:
        wait_file(ready, proc)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=STOP_TIMEOUT_S)
        assert proc.returncode == 0
    finally:
        stop(proc)


def test_bad_config_file_fails_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad-router.json5"
    bad.write_text('{ mode: "router", listen: { endpoints: [ }')
    proc = start_router("--config", str(bad))
    try:
        _, err = proc.communicate(timeout=START_TIMEOUT_S)
        assert proc.returncode != 0
        assert "bad-router.json5" in err
    finally:
        stop(proc)


def test_embedded_default_config_is_a_loopback_router_without_multicast() -> None:
    text = DEFAULT_CONFIG_FILE.read_text()
    conf = ConnectionConfig(mode="router", config_file=DEFAULT_CONFIG_FILE).to_zenoh()
    assert '"tcp/127.0.0.1:7447"' in conf.get_json("listen/endpoints")
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert '"router":true' in conf.get_json("timestamping/enabled").replace(" ", "")
    assert "//" in text  # the file explains itself
