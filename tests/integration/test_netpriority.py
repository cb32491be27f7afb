"""`--net-priority`: a process's Zenoh network threads under SCHED_FIFO, and a clear warning (with the
session still working) where the process lacks the privilege. Each case runs in a child process: the
Zenoh runtime's threads live as long as their process, and this one's must keep normal priority."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
from typing import Any

import pytest

from shared.transport import add_connection_flags, connection_from_args, prioritize_network_threads

CHILD_TIMEOUT_S = 60.0

# Opens a router and a client with net_priority, sends one sample through, and prints the threads'
# policies and what came through.
CHILD = textwrap.dedent(
    """
    import json, os, socket, sys, time
    from shared.transport import ConnectionConfig, Inbox, open_transport
    if sys.argv[2] == "drop":
        os.setuid(65534)  # nobody (after the imports: it may not read them): no CAP_SYS_NICE
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    prio = int(sys.argv[1])
    router = open_transport(ConnectionConfig(mode="router", listen=(ep,), net_priority=prio))
    client = open_transport(ConnectionConfig(mode="client", connect=(ep,), net_priority=prio))
    inbox = Inbox()
    client.subscribe("t/**", inbox)
    got = None
    deadline = time.monotonic() + 10
    while got is None and time.monotonic() < deadline:
        router.put("t/x", b"hi")
        got = inbox.get(0.1)
    threads = {}
    for tid in os.listdir("/proc/self/task"):
        name = open(f"/proc/self/task/{tid}/comm").read().strip()
        policy = os.sched_getscheduler(int(tid))
        prio_now = os.sched_getparam(int(tid)).sched_priority
        threads[tid] = [name, policy == os.SCHED_FIFO, prio_now]
    client.close()
    router.close()
    payload = None if got is None else got.payload.decode()
    print(json.dumps({"got": payload, "threads": list(threads.values())}))
    """
)


def _child(priority: int, *, drop: bool = False) -> tuple[dict[str, Any], str]:
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(priority), "drop" if drop else "keep"],
        capture_output=True,
        text=True,
        timeout=CHILD_TIMEOUT_S,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def _network(threads: list[list[Any]]) -> list[list[Any]]:
    return [t for t in threads if str(t[0]).split("-")[0] in ("app", "acc", "tx", "rx", "net")]


@pytest.mark.skipif(os.geteuid() != 0, reason="raising threads to SCHED_FIFO needs root or CAP_SYS_NICE")
def test_network_threads_run_under_sched_fifo_and_the_session_works() -> None:
    out, _ = _child(7)
    assert out["got"] == "hi"
    net = _network(out["threads"])
    assert any(name.startswith("rx-") for name, _, _ in net) and any(n.startswith("tx-") for n, _, _ in net)
    assert all(fifo and prio == 7 for _, fifo, prio in net), net
    others = [t for t in out["threads"] if t not in net]
    assert any(name == "python" and not fifo for name, fifo, _ in others), "the main thread keeps its policy"


def test_without_the_privilege_it_warns_and_the_session_still_works() -> None:
    if os.geteuid() != 0 and _may_use_rt():
        pytest.skip("this unprivileged user may use real-time priorities (RLIMIT_RTPRIO)")
    out, err = _child(7, drop=os.geteuid() == 0)
    assert out["got"] == "hi"
    assert all(not fifo for _, fifo, _ in _network(out["threads"]))
    assert "cannot raise the Zenoh network threads to SCHED_FIFO 7" in err
    assert "CAP_SYS_NICE" in err


def _may_use_rt() -> bool:
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return soft != 0


def test_priority_zero_leaves_the_threads_alone() -> None:
    out, err = _child(0)
    assert out["got"] == "hi"
    assert all(not fifo for _, fifo, _ in _network(out["threads"]))
    assert "SCHED_FIFO" not in err


def test_flag_parses_and_rejects_out_of_range(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    add_connection_flags(parser)
    assert connection_from_args(parser.parse_args([])).net_priority == 0
    assert connection_from_args(parser.parse_args(["--net-priority", "10"])).net_priority == 10
    with pytest.raises(SystemExit):
        parser.parse_args(["--net-priority", "100"])
    assert "--net-priority" in capsys.readouterr().err


def test_priority_out_of_range_is_a_value_error() -> None:
    with pytest.raises(ValueError, match=r"\[1, 99\]"):
        prioritize_network_threads(0)
