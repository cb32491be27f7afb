"""Central control mode with real processes: the central host and a central robot close the loop
over Zenoh."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable

import pytest

from shared.codec import decode_for_key, encode
from shared.keys import Keys
from shared.maps.scenario import load_scenario
from shared.messages import Pose, Route, WheelCommand
from shared.transport import Inbox, Received, ZenohTransport
from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(120)


# --- real processes ---------------------------------------------------------------------------------------


def _wait(cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


def test_central_host_and_central_robot_processes_close_the_loop(
    router_endpoint: str, client: ZenohTransport
) -> None:
    keys = Keys("centraltest")
    cmds: Inbox[Received] = Inbox()
    poses: Inbox[Received] = Inbox()
    client.subscribe(keys.cmd("r1"), cmds)
    client.subscribe(keys.pose("r1"), poses)
    common = ["--fleet", keys.fleet, "--connect", router_endpoint]
    host = subprocess.Popen(
        [sys.executable, "-m", "edgefleet", "central", *common],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    robot = subprocess.Popen(
        [sys.executable, "-m", "edgefleet", "robot", "--id", "r1", "--control", "central", *common],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    procs = [host, robot]
    try:
        seen_cmds: list[WheelCommand] = []
        seen_poses: list[Pose] = []

        def collect() -> bool:
            """Take in what arrived; whether a command has come."""
            for sample in cmds.drain():
                msg = decode_for_key(sample.key, sample.payload)
                assert isinstance(msg, WheelCommand)
                seen_cmds.append(msg)
            for sample in poses.drain():
                msg = decode_for_key(sample.key, sample.payload)
                assert isinstance(msg, Pose)
                seen_poses.append(msg)
            return bool(seen_cmds)

        # the loop is up when commands answer the robot's scans
        assert _wait(collect, 60.0), [p.poll() for p in procs]
        start = load_scenario(ROOT / "scenarios/warehouse-small.toml").robot("r1").start
        assert math.hypot(seen_poses[-1].x_m - start[0], seen_poses[-1].y_m - start[1]) < 0.05
        route = Route(
            "r1", 1, time.time_ns(), 0, [(4.0, 2.0), (4.0, 5.0)], released=2, lease_s=60.0, goal_id="g"
        )

        def moved() -> bool:
            client.put(keys.route("r1"), encode(route))  # again until both sides have it (dups are dropped)
            collect()
            p = seen_poses[-1]
            return math.hypot(p.x_m - start[0], p.y_m - start[1]) > 0.5

        assert _wait(moved, 30.0), (seen_poses[-1], seen_cmds[-1])
        assert any(c.v_mps > 0.1 and c.route_seq == 1 for c in seen_cmds)
        assert seen_cmds[-1].for_seq > seen_cmds[0].for_seq

        for proc in procs:
            proc.send_signal(signal.SIGINT)
        outs = []
        for proc in procs:
            out, _ = proc.communicate(timeout=30)
            outs.append(out.decode(errors="replace"))
            assert proc.returncode == 0, outs[-1]
        assert "r1: controlling it centrally" in outs[0]
        assert "central control" in outs[1]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=10)
