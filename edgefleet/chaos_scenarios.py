"""The faults of `edgefleet chaos`: each `Fault` injects one fault into a running `ChaosRig`
(edgefleet.chaos_rig) and says when it ended and what "recovered" means; the observer's `GroundTruth`
(edgefleet.chaos_truth, re-exported here) judges it. The hostile-peer scenario, which kills nothing, is in
edgefleet.chaos_hostile.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from edgefleet.chaos_truth import GroundTruth, RobotTruth, beyond_end_m

if TYPE_CHECKING:
    from edgefleet.chaos_rig import ChaosRig, ChaosSettings


# ---- the faults -------------------------------------------------------------------------------------


@dataclass
class FaultWindow:
    """One injected fault: when it started and ended (wall ns), which robots must recover and from which
    route term on, and what the fault itself measured."""

    start_ns: int
    end_ns: int
    robots: list[str]
    min_term: int | None = None
    details: dict[str, Any] = field(default_factory=dict)


class Fault:
    """A scenario: `needs` names what it requires, `prepare` adds processes before the fleet settles,
    `inject` runs the fault, `after` adds figures once the fleet recovered (or gave up), `finish` adds
    top-level figures at the end of the run (before the robots are frozen), and `problems` judges."""

    name = ""
    recovery = ""  # what recovery_s measures, in words (goes into the JSON)
    needs_standby = False
    tolerates_exits = False  # a fleet process that exits is a finding (rig.crashed), not the end of the run
    default_duration_s = 30.0  # `--duration` when none is given

    def prepare(self, rig: ChaosRig) -> None:
        """Extra processes (a standby edge), observers; runs before the robots start."""

    def inject(self, rig: ChaosRig) -> FaultWindow:
        raise NotImplementedError

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        return {}

    def finish(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        """Top-level result fields, read once the run's `--duration` is over."""
        return {}

    def problems(self, result: dict[str, Any], settings: ChaosSettings) -> list[str]:
        """What the findings `result` show went wrong (empty: ok)."""
        problems = []
        if not result["recovered"]:
            problems.append(f"not recovered within {settings.recovery_timeout_s:g} s")
        if result["collisions"]:
            problems.append(f"{result['collisions']} collision(s)")
        if result["lease_overruns"]:
            problems.append(f"{result['lease_overruns']} lease overrun(s)")
        if result["sightings_lost"]:
            problems.append(f"{result['sightings_lost']} sighting(s) lost")
        return problems


def since_s(t_ns: int | None, t0_ns: int) -> float | None:
    return None if t_ns is None else round((t_ns - t0_ns) / 1e9, 3)


def routes_again(rig: ChaosRig, window: FaultWindow) -> dict[str, float | None]:
    return {
        rid: since_s(
            rig.truth.first_route_ns(rid, since_ns=window.end_ns, min_term=window.min_term), window.end_ns
        )
        for rid in window.robots
    }


class EdgeKill(Fault):
    name = "edge-kill"
    recovery = (
        "edge SIGKILL (t=0) and an immediate restart; recovery: every robot drives a route of the restarted "
        "edge's (higher) term, reported by its status, and moves again"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        old_term = rig.active_term()
        t0 = rig.mark_fault()
        rig.kill_edge("edge")
        rig.start_edge("edge-restarted", edge_id="edge-1")
        window = FaultWindow(t0, t0, rig.robot_ids, min_term=(old_term or 0) + 1)
        window.details["old_term"] = old_term
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        serving = rig.presence_change_ns("edge", "edge-1", True, window.start_ns)
        return {
            "new_term": rig.active_term(),
            "restarted_edge_serving_s": since_s(serving, window.start_ns),  # process start, imports, state
            "routes_again_s": routes_again(rig, window),
        }


class EdgeKillStandby(Fault):
    name = "edge-kill-standby"
    needs_standby = True
    recovery = (
        "primary edge SIGKILL (t=0), the standby takes over; recovery: every robot drives a route of the "
        "standby's (higher) term and moves again. routes_again_s: the standby's first route per robot"
    )

    def prepare(self, rig: ChaosRig) -> None:
        rig.start_edge("standby", edge_id="edge-2", standby=True)

    def inject(self, rig: ChaosRig) -> FaultWindow:
        old_term = rig.active_term()
        t0 = rig.mark_fault()
        rig.kill_edge("edge")
        window = FaultWindow(t0, t0, rig.robot_ids, min_term=(old_term or 0) + 1)
        window.details["old_term"] = old_term
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        again = routes_again(rig, window)
        times = [v for v in again.values() if v is not None]
        return {
            "new_term": rig.active_term(),
            "routes_again_s": again,
            "routes_again_max_s": max(times) if len(times) == len(again) else None,
            "edge_token_lost_s": since_s(
                rig.presence_change_ns("edge", "edge-1", False, window.start_ns), window.start_ns
            ),
        }


class RobotKill(Fault):
    name = "robot-kill"
    recovery = (
        "SIGKILL of the last robot's process (t=0); recovery: the edge's registry no longer lists it alive "
        "and every other robot drives a route sent after the kill and moves"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        victim = rig.robot_ids[-1]
        t0 = rig.mark_fault()
        rig.signal_robot(victim, signal.SIGKILL)
        rig.truth.robots[victim].parked = True
        dropped = rig.wait_edge_alive(victim, alive=False, timeout_s=4 * rig.settings.link_lease_s + 3)
        window = FaultWindow(t0, t0, [r for r in rig.robot_ids if r != victim])
        window.details.update(
            victim=victim,
            presence_lost_s=since_s(rig.presence_change_ns("robot", victim, False, t0), t0),
            edge_dropped_s=since_s(dropped, t0),
        )
        return window


class RobotFreeze(Fault):
    name = "robot-freeze"
    recovery = (
        "SIGSTOP of the last robot's process for --fault-s, then SIGCONT (t=0 at SIGCONT); recovery: every "
        "robot, the thawed one included, drives a route sent after the SIGCONT and moves. The edge must "
        "notice the frozen robot within its link lease (presence_lost_s, edge_dropped_s from t=SIGSTOP)"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        victim = rig.robot_ids[-1]
        t0 = rig.mark_fault()
        rig.signal_robot(victim, signal.SIGSTOP)
        rig.truth.robots[victim].parked = True
        freeze_s = rig.settings.fault_s
        dropped = rig.wait_edge_alive(victim, alive=False, timeout_s=freeze_s)
        rig.sleep(max(0.0, freeze_s - (time.time_ns() - t0) / 1e9))
        rig.signal_robot(victim, signal.SIGCONT)
        t1 = time.time_ns()
        rig.truth.robots[victim].parked = False
        lease_s = rig.settings.link_lease_s
        presence = rig.presence_change_ns("robot", victim, False, t0)
        window = FaultWindow(t0, t1, rig.robot_ids)
        window.details.update(
            victim=victim,
            frozen_s=round((t1 - t0) / 1e9, 3),
            link_lease_s=lease_s,
            presence_lost_s=since_s(presence, t0),
            edge_dropped_s=since_s(dropped, t0),
            noticed_within_lease=presence is not None and (presence - t0) / 1e9 <= lease_s + 0.5,
        )
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        victim = window.details["victim"]
        back = rig.presence_change_ns("robot", victim, True, window.end_ns)
        return {"presence_back_s": since_s(back, window.end_ns), "routes_again_s": routes_again(rig, window)}


class LinkCut(Fault):
    name = "link-cut"
    recovery = (
        "every robot's link emulator cut for --fault-s (t=0 when the links come back up); recovery: every "
        "robot drives a route sent after the cut and moves"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        t0 = rig.mark_fault()
        for emu in rig.emulators.values():
            emu.cut(rig.settings.fault_s)
        rig.sleep(max(0.0, rig.settings.fault_s - (time.time_ns() - t0) / 1e9))
        t1 = time.time_ns()
        window = FaultWindow(t0, t1, rig.robot_ids)
        lost = {r: since_s(rig.presence_change_ns("robot", r, False, t0), t0) for r in rig.robot_ids}
        window.details.update(cut_s=round((t1 - t0) / 1e9, 3), presence_lost_s=lost)
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        back = {
            r: since_s(rig.presence_change_ns("robot", r, True, window.end_ns), window.end_ns)
            for r in rig.robot_ids
        }
        return {"presence_back_s": back, "routes_again_s": routes_again(rig, window)}


class RouterRestart(Fault):
    name = "router-restart"
    recovery = (
        "router SIGKILL (t=0) and an immediate restart on the same port; recovery: every robot drives a "
        "route sent after the restart and moves. The observer is blind while the router is down"
    )

    def inject(self, rig: ChaosRig) -> FaultWindow:
        t0 = rig.mark_fault()
        rig.kill_router()
        listening = rig.start_router("router-restarted")
        window = FaultWindow(t0, t0, rig.robot_ids)
        window.details["router_listening_s"] = since_s(listening, t0)
        return window

    def after(self, rig: ChaosRig, window: FaultWindow) -> dict[str, Any]:
        return {"routes_again_s": routes_again(rig, window)}


BASIC_FAULTS: tuple[type[Fault], ...] = (
    EdgeKill,
    EdgeKillStandby,
    RobotKill,
    RobotFreeze,
    LinkCut,
    RouterRestart,
)
"""The faults of processes and links (edgefleet.chaos_hostile adds the hostile peer)."""


__all__ = [
    "BASIC_FAULTS",
    "Fault",
    "FaultWindow",
    "GroundTruth",
    "RobotTruth",
    "beyond_end_m",
    "routes_again",
    "since_s",
]
