"""End to end, real processes: a client written with only the `zenoh` and `msgpack` packages (no edgefleet
code) reads a robot's pose and sends it a goal; the edge answers with a route to that goal (issue 4).

The client is a standalone script run with the venv's Python, so nothing of edgefleet is imported into it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.support.fleet import Fleet

pytestmark = pytest.mark.timeout(150)

CLIENT = textwrap.dedent(
    '''
    """A plain client: zenoh + msgpack only. Prints one JSON line: the pose it read and the route it got."""
    import json
    import sys
    import time

    import msgpack
    import zenoh

    endpoint, robot_id, goal_x, goal_y = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
    prefix = f"edgefleet/demo/robot/{robot_id}"
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")


    def next_dict(sub, deadline, want):
        while time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.02)
                continue
            msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            if want(msg):
                return msg
        return None


    with zenoh.open(conf) as session:
        poses = session.declare_subscriber(f"{prefix}/pose")
        routes = session.declare_subscriber(f"{prefix}/route")
        pose = next_dict(poses, time.monotonic() + 30, lambda m: m.get("type") == "pose")
        goal_id = f"plain-{time.time_ns()}"
        goal = {
            "type": "goal",
            "robot_id": robot_id,
            "goal_id": goal_id,
            "stamp_ns": time.time_ns(),
            "x_m": goal_x,
            "y_m": goal_y,
            "version": 1,
        }
        session.put(f"{prefix}/goal", msgpack.packb(goal))
        route = next_dict(routes, time.monotonic() + 40, lambda m: m.get("goal_id") == goal_id)
        poses.undeclare()
        routes.undeclare()
    project = ("edgefleet", "shared", "robot_agent", "edge_server")
    leaked = sorted(m for m in sys.modules if m.split(".")[0] in project)
    print(json.dumps({"pose": pose, "goal": goal, "route": route, "project_modules": leaked}))
    '''
)


def test_plain_msgpack_zenoh_client_reads_a_pose_and_sends_a_goal(fleet: Fleet, tmp_path: Path) -> None:
    script = tmp_path / "plain_client.py"
    script.write_text(CLIENT)
    assert "edgefleet." not in CLIENT.replace("edgefleet/demo", "")  # no project import, only the key
    fleet.start_router()
    fleet.start_edge("--no-tasks")
    fleet.start_robots("a")
    fleet.wait_edge(fleet.session(), alive=("a",))

    goal_xy = (10.0, 9.0)
    argv = [sys.executable, str(script), fleet.endpoint, "a", *map(str, goal_xy)]
    done = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=100)
    assert done.returncode == 0, done.stderr[-3000:] + fleet.logs()
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["project_modules"] == [], out["project_modules"]

    pose = out["pose"]
    assert pose is not None, "the plain client read no pose"
    assert pose["type"] == "pose" and pose["robot_id"] == "a"
    for name in ("seq", "stamp_ns", "x_m", "y_m", "heading_rad", "speed_mps", "version"):
        assert name in pose, pose
    assert abs(pose["x_m"] - 17.0) < 0.5 and abs(pose["y_m"] - 8.5) < 0.5  # a's start: it has no goal

    route = out["route"]
    assert route is not None, f"no route for the client's goal\n{fleet.logs()}"
    assert route["type"] == "route" and route["robot_id"] == "a"
    assert route["goal_id"] == out["goal"]["goal_id"]
    last_x, last_y = route["waypoints"][-1]
    assert abs(last_x - goal_xy[0]) < 0.01 and abs(last_y - goal_xy[1]) < 0.01, route["waypoints"]
    fleet.check_alive()
