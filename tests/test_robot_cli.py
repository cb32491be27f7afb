"""`edgefleet robot` as a real process against a real Zenoh router on 127.0.0.1 (multicast off, no mocks),
and the start poses it gives robots the scenario does not list."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from robot_agent.agent_cli import DEFAULT_SCENARIO, robot_ids
from robot_agent.fleet import spawn_starts
from shared.codec import decode_for_key
from shared.keys import Keys, RobotTopic, parse_key
from shared.maps.scenario import load_scenario
from shared.messages import Pose
from shared.transport import ConnectionConfig, Inbox, PresenceEvent, Received, ZenohTransport, open_transport

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
KEYS = Keys("clitest")
WAIT_S = 40.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_transport(ConnectionConfig(mode="router", listen=(endpoint,)))
    try:
        yield endpoint
    finally:
        router.close()


@pytest.fixture
def client(router_endpoint: str) -> Iterator[ZenohTransport]:
    session = open_transport(ConnectionConfig(mode="client", connect=(router_endpoint,)))
    try:
        yield session
    finally:
        session.close()


def _wait(cond: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False


def test_two_robots_publish_poses_and_liveliness_then_stop_cleanly_on_sigint(
    router_endpoint: str, client: ZenohTransport
) -> None:
    poses: Inbox[Received] = Inbox()
    presence: Inbox[PresenceEvent] = Inbox()
    client.subscribe(KEYS.all_robots(RobotTopic.POSE), poses)
    client.watch_presence(KEYS.alive_robots(), presence)
    argv = [sys.executable, "-m", "edgefleet", "robot", "--count", "2", "--fleet", KEYS.fleet]
    argv += ["--connect", router_endpoint, "--pose-rate-hz", "10"]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        seen_poses: dict[str, Pose] = {}
        alive: dict[str, bool] = {}

        def collect() -> bool:
            for sample in poses.drain():
                msg = decode_for_key(sample.key, sample.payload)  # a valid pose of the key's robot
                assert isinstance(msg, Pose)
                seen_poses[msg.robot_id] = msg
            for event in presence.drain():
                robot_id = parse_key(event.key).robot_id
                assert robot_id is not None
                alive[robot_id] = event.alive
            return set(seen_poses) == {"r1", "r2"} and alive == {"r1": True, "r2": True}

        assert _wait(collect, WAIT_S), (seen_poses, alive, proc.poll())
        scenario = load_scenario(ROOT / DEFAULT_SCENARIO)
        for robot_id, pose in seen_poses.items():
            x, y, _ = scenario.robot(robot_id).start
            assert math.hypot(pose.x_m - x, pose.y_m - y) < 0.5  # no route: it stays where it started

        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out.decode(errors="replace")
        text = out.decode(errors="replace")
        assert "r1: started at" in text and "r2: started at" in text
        # its tokens went with its sessions
        assert _wait(lambda: collect() or alive == {"r1": False, "r2": False}, 10.0), alive
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)


def test_extra_robots_get_deterministic_starts_well_apart() -> None:
    scenario = load_scenario(ROOT / DEFAULT_SCENARIO)
    assert robot_ids(scenario, ids=None, count=2) == ["r1", "r2"]
    assert robot_ids(scenario, ids=None, count=6) == ["r1", "r2", "r3", "r4", "r5", "r6"]
    assert robot_ids(scenario, ids=["a", "r1"], count=None) == ["a", "r1"]
    taken = [r.start[:2] for r in scenario.robots]
    starts = spawn_starts(scenario, 8, taken=taken)
    assert starts == spawn_starts(scenario, 8, taken=taken)
    points = [*taken, *(s[:2] for s in starts)]
    gaps = [math.dist(a, b) for i, a in enumerate(points) for b in points[i + 1 :]]
    assert min(gaps) >= 2.0
    assert all(scenario.grid.is_free_point([s[:2]])[0] for s in starts)
    for x, y, _ in starts:
        assert all(o.signed_distance([(x, y)])[0] >= 1.0 for o in scenario.hidden_obstacles)
