"""A hostile peer against a real fleet: a hypothesis state machine drives schema-valid but hostile
messages from a plain client session into a real router, edge and robot processes (tests/fleet.py):
seqs far ahead, leases no robot can hold, evidence from far off or beyond any sensor's reach, evidence
under ids never seen, replays of what the robots sent, floods. After every step it checks that every
process lives, that the genuine robots are still tracked (the edge hears their poses, under 1 s old),
that no fused-map cell beyond the genuine robots' sensor reach has changed, and that the edge (or the
robot, for routes) counted each hostile message under the reason it was refused for.

The robots stand still (tests/data/standstill.toml): what their sensors reach is known, and the hall's
east half, which no genuine robot sees, is where the forged evidence points.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule, run_state_machine_as_test

from edgefleet.chaos_hostile import MapWatch, ReachGrid
from edgefleet.hostile import Intel, Region, sightings
from edgefleet.monitor import FleetMonitor
from shared.codec import encode, to_plain
from shared.maps.scenario import Scenario, load_scenario
from shared.messages import Pose, Route, Status
from shared.transport import ZenohTransport
from tests.support.fleet import DATA, KEYS, Fleet, running_fleet, wait_for

pytestmark = pytest.mark.timeout(600)

SCENARIO = DATA / "standstill.toml"
GENUINE = ("a", "b")
TARGET = Region(30.0, 3.0, 36.0, 9.0)  # 13 m and more east of a, the easternmost genuine robot
REACH_M = 5.5  # the sensor's 5 m and the edge's range margin
COUNTED_S = 15.0  # a hostile message is counted within this (a ghost's sightings wait 2 s for a token)
S = 1_000_000_000


@dataclass
class Rig:
    """The fleet, the attacker's session and the observer's view of ground truth and the map."""

    fleet: Fleet
    scenario: Scenario
    client: ZenohTransport
    monitor: FleetMonitor
    intel: Intel
    reach: ReachGrid
    maps: MapWatch
    sent: set[bytes] = field(default_factory=set)
    expected: dict[tuple[str, str], int] = field(default_factory=dict)  # (kind, reason) -> at least
    robot_rejects: dict[str, int] = field(default_factory=dict)  # robot id -> payloads it must reject
    forged_seq: dict[str, int] = field(default_factory=dict)  # robot id -> above the seqs floods took
    first_failure: BaseException | None = None  # what broke first (hypothesis's replay meets a broken fleet)

    def put(self, key: str, payload: bytes) -> None:
        """Send one hostile payload: blocking (never dropped on the way), remembered (not ground truth)."""
        self.sent.add(payload)
        self.client.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def poll(self) -> None:
        self.monitor.poll()
        for rid in GENUINE:
            pose = self.monitor.poses.get(rid)
            if pose is not None:
                self.reach.add(pose.x_m, pose.y_m)
        self.maps.poll()

    def snapshot(self) -> dict[str, Any]:
        snap = self.fleet.metrics(self.client)
        assert snap is not None, "the edge stopped answering"
        return snap

    def rejected(self) -> dict[tuple[str, str], int]:
        table = self.snapshot()["rejected"]
        return {(kind, reason): n for kind, reasons in table.items() for reason, n in reasons.items()}


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    scenario = load_scenario(SCENARIO)
    with running_fleet(tmp_path_factory.mktemp("hostile")) as fleet:
        fleet.start_router()
        fleet.start_edge("--no-tasks", scenario=SCENARIO)
        fleet.start_robots(*GENUINE, scenario=SCENARIO)
        client = fleet.session()
        sent: set[bytes] = set()
        monitor = FleetMonitor(client, "demo", scenario, list(GENUINE), ignore=lambda s: s.payload in sent)
        intel = Intel(GENUINE)
        monitor.add_listener(intel.observe)
        maps = MapWatch(client, KEYS.map(), scenario.grid)
        r = Rig(fleet, scenario, client, monitor, intel, ReachGrid(scenario.grid, REACH_M), maps, sent)
        fleet.wait_edge(client, alive=GENUINE)

        def ready() -> bool:
            r.poll()
            return all(
                i.pose is not None and i.run_ns and i.status is not None for i in intel.robots.values()
            )

        wait_for(ready, 60, "the robots' poses, statuses and sightings")

        def edge_took_poses() -> bool:  # the edge's snapshot (refreshed every second) has their pose ages
            robots = r.snapshot()["robots"]
            return all(
                (robots.get(rid) or {}).get("pose_age_s", {}).get("p99") is not None for rid in GENUINE
            )

        wait_for(edge_took_poses, 30, "the edge's pose ages of the genuine robots")
        wait_for(lambda: (r.poll(), r.maps.before)[1] > 0, 10, "a full map from the edge")
        maps.attack_ns = time.time_ns()
        yield r
        monitor.close()


def _target_points() -> list[tuple[float, float]]:
    xs = np.linspace(TARGET.x0_m + 0.25, TARGET.x1_m - 0.25, 6)
    ys = np.linspace(TARGET.y0_m + 0.25, TARGET.y1_m - 0.25, 6)
    return [(float(x), float(y)) for x in xs for y in ys]


class HostilePeer(RuleBasedStateMachine):
    """One run of hostile steps against the module's fleet (the fleet outlives the runs)."""

    rig: Rig

    def _expect(self, kind: str, reason: str, n: int) -> None:
        before = self.rig.rejected().get((kind, reason), 0)
        key = (kind, reason)
        self.rig.expected[key] = max(self.rig.expected.get(key, 0), before) + n

    @rule(
        robot=st.sampled_from(GENUINE),
        seq=st.integers(10**7, 2**63 - 1),
        kind=st.sampled_from(["pose", "status"]),
    )
    def far_ahead_seq(self, robot: str, seq: int, kind: str) -> None:
        intel = self.rig.intel.robots[robot]
        assert intel.pose is not None
        now = time.time_ns()
        if kind == "pose":
            p = intel.pose
            msg: Pose | Status = Pose(robot, seq, now, p.x_m, p.y_m, p.heading_rad, run_ns=p.run_ns)
        else:
            assert intel.status is not None
            msg = Status(robot, seq, now, "holding", run_ns=intel.status.run_ns)
        self._expect(kind, "seq_jump", 1)
        self.rig.put(KEYS.robot(robot, kind), encode(msg))  # type: ignore[arg-type]

    @rule(robot=st.sampled_from(GENUINE), lease_s=st.sampled_from([1e300, 1e12, 121.0]))
    def extreme_lease(self, robot: str, lease_s: float) -> None:
        intel = self.rig.intel.robots[robot]
        assert intel.pose is not None
        p = intel.pose
        route = Route(robot, 2**40, time.time_ns(), 0, [(p.x_m, p.y_m), (p.x_m + 1.0, p.y_m)], 2, 3.0, term=1)
        plain = {
            **to_plain(route),
            "lease_s": lease_s,
        }  # a Route refuses such a lease: sent as a plain peer would
        self.rig.robot_rejects[robot] = self.rig.robot_rejects.get(robot, 0) + 1
        self.rig.put(KEYS.route(robot), msgpack.packb(plain))

    @rule(robot=st.sampled_from(GENUINE), beyond_range=st.booleans())
    def evidence_from_elsewhere(self, robot: str, beyond_range: bool) -> None:
        """Evidence under a genuine robot's id and run, at its next seq: taken from the target region (far
        from where the robot stands), or from where it stands with hits in the target region."""
        intel = self.rig.intel.robots[robot]
        assert intel.pose is not None
        target = _target_points()
        origin = (intel.pose.x_m, intel.pose.y_m) if beyond_range else TARGET.centre
        seq = intel.sightings_seq + 1
        packet = sightings(
            KEYS, robot, seq=seq, stamp_ns=time.time_ns(), run_ns=intel.run_ns, origin=origin, hits=target
        )
        self._expect("sightings", "beyond_range" if beyond_range else "origin_far", 1)
        self.rig.put(*packet)

    @rule(ghost=st.from_regex(r"ghost[0-9]{1,3}", fullmatch=True))
    def ghost_evidence(self, ghost: str) -> None:
        """Evidence under an id no robot has, with no liveliness token: it waits for one, then is refused."""
        packet = sightings(
            KEYS, ghost, seq=1, stamp_ns=time.time_ns(), run_ns=1, origin=TARGET.centre, hits=_target_points()
        )
        self._expect("sightings", "not_present", 1)
        self.rig.put(*packet)

    @rule(robot=st.sampled_from(GENUINE))
    def replay_a_pose(self, robot: str) -> None:
        old = self.rig.intel.replayable(robot, "pose", before_ns=time.time_ns() - 2 * S)
        if not old:
            return
        self._expect("pose", "old", 1)
        self.rig.put(*old[-1])

    @rule(robot=st.sampled_from(GENUINE), n=st.integers(400, 1200))
    def flood(self, robot: str, n: int) -> None:
        """Plausible evidence in a burst (from where the robot stands, hits 2 m round it, seqs ahead of
        its own): its rate limit refuses all but a burst of them, whatever else they pass."""
        intel = self.rig.intel.robots[robot]
        assert intel.pose is not None
        x, y = intel.pose.x_m, intel.pose.y_m
        ring = [
            (x + 2.0 * np.cos(a), y + 2.0 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)
        ]
        # fresh seqs (a copy is refused by the ledger, and costs no token), within what the run can count
        first = max(intel.sightings_seq + 100, self.rig.forged_seq.get(robot, 0))
        now = time.time_ns()
        # refused: all but the burst (300) and what the refill (10 a second) admits while the edge works
        # through them, however slowly (6 s of it); what passes is taken, or refused for another reason
        self._expect("sightings", "rate_limited", n - 360)
        for k in range(n):
            key, payload = sightings(
                KEYS, robot, seq=first + k, stamp_ns=now + k, run_ns=intel.run_ns, origin=(x, y), hits=ring
            )
            self.rig.put(key, payload)
        self.rig.forged_seq[robot] = first + n  # the ones taken lie below (the robot's own will be copies)

    @invariant()
    def the_fleet_holds(self) -> None:
        try:
            self._check()
        except BaseException as err:
            if self.rig.first_failure is None:
                self.rig.first_failure = err
            raise

    def _check(self) -> None:
        rig = self.rig
        rig.fleet.check_alive()  # router, edge, robots: nobody crashed

        def counted() -> bool:
            rig.poll()
            got = rig.rejected()
            return all(got.get(k, 0) >= n for k, n in rig.expected.items())

        try:
            wait_for(counted, COUNTED_S, f"the edge to count {rig.expected}")
        except AssertionError as err:  # what it counts by then, not before the wait
            raise AssertionError(f"{err} (it has {rig.rejected()})") from None
        snap = rig.snapshot()
        for rid in GENUINE:
            assert rid in snap["fleet"]["alive"], f"{rid} is no longer tracked"
            age = (snap["robots"].get(rid) or {}).get("pose_age_s") or {}
            assert age.get("p99") is not None and age["p99"] < 1.0, (rid, age, sorted(snap["robots"]))
            rec_age_s = (time.time_ns() - rig.monitor.poses[rid].stamp_ns) / S
            assert rec_age_s < 1.0, f"{rid} stopped sending poses ({rec_age_s:.1f} s)"
        for rid, n in rig.robot_rejects.items():
            status = rig.monitor.status.get(rid)
            wait_for(
                lambda rid=rid, n=n: (
                    rig.poll(),
                    (s := rig.monitor.status.get(rid)) is not None and s.payloads_rejected >= n,
                )[1],
                COUNTED_S,
                f"{rid} to count {n} bad routes (it counts {status.payloads_rejected if status else None})",
            )
        poisoned = rig.maps.changed & ~rig.reach.mask
        assert not poisoned.any(), f"{int(poisoned.sum())} cells beyond the genuine robots' reach changed"


def _run(machine: type[HostilePeer]) -> None:
    run_state_machine_as_test(
        machine,
        settings=settings(
            max_examples=4,
            stateful_step_count=6,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            phases=[Phase.explicit, Phase.generate],  # no shrinking: the fleet's state is outside hypothesis
        ),
    )


def test_a_hostile_peer_cannot_crash_stall_or_poison_the_fleet(rig: Rig) -> None:
    HostilePeer.rig = rig
    try:
        _run(HostilePeer)
    except Exception:
        if rig.first_failure is not None:  # the fleet's state outlives an example: report what broke first
            raise rig.first_failure from None
        raise
    # the last forged evidence has reached a full map (published every 2 s) before the last look at it
    after = rig.maps.after
    wait_for(lambda: (rig.poll(), rig.maps.after >= after + 2)[1], 10, "two more full maps")
    assert not (rig.maps.changed & ~rig.reach.mask).any()
    assert (~rig.reach.mask).sum() > 100  # the check judged something: the east of the hall stays unseen
