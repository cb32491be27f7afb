"""The one conftest of the suite: the layers, the unit layer's guard, and the shared fixtures.

Layers follow the folders, and each test gets the marker of its folder:

- `tests/unit/<package>/` (`-m unit`, `make test-fast`): no network, no subprocess. The guard below turns a
  Zenoh session, a child process or an inet socket opened by a unit test into a failure that names it;
- `tests/integration/` (`-m integration`): real Zenoh sessions on 127.0.0.1 and real processes;
- `tests/e2e/` (`-m e2e`): whole fleets of processes, faults, the compose stack.

Fixtures: `router_endpoint` (a real Zenoh router, a Python session in router mode, on a free port),
`client` (a client session on it) and `fleet` (router, edge and robots as real processes,
tests/support/fleet.py). Every session and process they open is closed after the test, also when it fails.
"""

from __future__ import annotations

import multiprocessing.process
import platform
import socket
import subprocess
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from shared.transport import ConnectionConfig, ZenohTransport, open_transport
from tests.support.fleet import Fleet, free_port, running_fleet
from tests.support.paths import MAPS_MISSING

LAYERS = ("unit", "integration", "e2e")
platform.processor()  # computed once, by `uname -p`: that child of the standard library is not a test's
TESTS = Path(__file__).resolve().parent


def _layer(path: Path) -> str | None:
    try:
        top = path.resolve().relative_to(TESTS).parts[0]
    except (ValueError, IndexError):
        return None
    return top if top in LAYERS else None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        layer = _layer(Path(str(item.fspath)))
        if layer is None:
            raise pytest.UsageError(
                f"{item.nodeid}: a test lives in tests/unit, tests/integration or tests/e2e"
            )
        item.add_marker(getattr(pytest.mark, layer))


class LayerViolation(AssertionError):
    """A unit test reached for the network or a process."""


def _refuse(what: str) -> Any:
    def refused(*args: Any, **kwargs: Any) -> Any:
        raise LayerViolation(f"a unit test may not {what}: move it to tests/integration/")

    return refused


@pytest.fixture(autouse=True)
def _unit_layer_guard(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Unit tests run with Zenoh sessions, child processes and inet sockets refused."""
    if _layer(Path(str(request.node.fspath))) != "unit":
        return
    import zenoh

    monkeypatch.setattr(zenoh, "open", _refuse("open a Zenoh session"))
    monkeypatch.setattr(subprocess.Popen, "__init__", _refuse("start a subprocess"))
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", _refuse("start a process"))
    real_socket = socket.socket

    class GuardedSocket(real_socket):  # type: ignore[misc,valid-type]
        def connect(self, address: Any) -> None:
            if self.family in (socket.AF_INET, socket.AF_INET6):
                raise LayerViolation(
                    "a unit test may not connect an inet socket: move it to tests/integration/"
                )
            super().connect(address)

        def bind(self, address: Any) -> None:
            if self.family in (socket.AF_INET, socket.AF_INET6):
                _refuse("bind an inet socket")()
            super().bind(address)

    monkeypatch.setattr(socket, "socket", GuardedSocket)


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """Skips grouped by reason, one line each (the reference maps' absence is one line, not 32)."""
    reasons: Counter[str] = Counter()
    for report in terminalreporter.stats.get("skipped", []):
        longrepr = report.longrepr
        reasons[longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)] += 1
    if not reasons:
        return
    terminalreporter.section("skipped, by reason")
    for reason, n in reasons.most_common():
        note = " (the tests that need them did not run)" if MAPS_MISSING in reason else ""
        terminalreporter.write_line(f"{n:4d}  {reason}{note}")


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    """A real Zenoh router on a free loopback port; its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_transport(ConnectionConfig(mode="router", listen=(endpoint,)))
    try:
        yield endpoint
    finally:
        router.close()


@pytest.fixture
def client(router_endpoint: str) -> Iterator[ZenohTransport]:
    """A client session connected to `router_endpoint`."""
    session = open_transport(ConnectionConfig(mode="client", connect=(router_endpoint,)))
    try:
        yield session
    finally:
        session.close()


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Fleet]:
    """A `Fleet` on a free port with its logs in `tmp_path`; every process and session is stopped after
    the test, also when it fails."""
    with running_fleet(tmp_path) as f:
        yield f
