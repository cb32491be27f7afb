"""The sightings verdict of an `edgefleet chaos` run: were the robots' sightings all integrated by the
edge that is active at the end? The robots are frozen (SIGSTOP) so that nothing is in flight, and each
robot's published sightings (the highest seq the observer saw: seqs count every sighting the robot sent,
seen or not) are compared with what the edge holds. A restarted or standby edge is held to the sightings
published from the fault on; an edge that ran throughout to all of them.
"""

from __future__ import annotations

import signal
import time
from typing import Any

from edge_server.ledger import held_after
from edgefleet.chaos_rig import ChaosRig
from edgefleet.chaos_scenarios import Fault

SIGHTINGS_SETTLE_S = 4.0
"""Before the sightings are compared, the edge gets this long to close its ledger's gaps (its repairs ask
the robots' caches, about 1.5 s after a gap opens)."""
_NEW_EDGE_FAULTS = ("edge-kill", "edge-kill-standby")  # the edge active at the end started at the fault


def edge_sightings(snap: dict[str, Any], rid: str, *, after_seq: int, up_to_seq: int) -> tuple[int, str]:
    """How many of `rid`'s sightings with seq in (`after_seq`, `up_to_seq`] the edge holds, and from
    which counters: its sightings ledger's row (`sightings` → robot: floor, highest seq, gaps; what a
    restarted edge resumed from its state file counts as held, and what it gave up does not) where the
    edge has one, else the sightings messages it received (all of them: exact only for `after_seq` 0)."""
    row = (snap.get("sightings") or {}).get(rid)
    if isinstance(row, dict) and isinstance(row.get("floor"), int):
        held = held_after(row, after_seq, up_to_seq) - int(row.get("lost", 0))
        return max(0, held), "held"
    traffic = ((snap.get("robots") or {}).get(rid) or {}).get("traffic") or {}
    messages = (traffic.get("sightings") or {}).get("messages")
    return (int(messages) if messages is not None else 0), "received"


def compare_sightings(rig: ChaosRig, fault: Fault) -> dict[str, Any]:
    """Let the edge close its gaps, freeze the robots for a fresh metrics snapshot, and compare (module
    docstring): the result fields `sightings`, `sightings_lost` (or `sightings_lost_measured` where the
    edge has no ledger rows) and their notes."""
    assert rig.monitor is not None
    t_settle = time.time_ns()
    settled = rig.wait(lambda: _no_gaps(rig), SIGHTINGS_SETTLE_S)
    settle_s = round((time.time_ns() - t_settle) / 1e9, 3)
    snap = _frozen_snapshot(rig)
    new_edge = fault.name in _NEW_EDGE_FAULTS
    per_robot, lost_total, methods = _per_robot(rig, snap, new_edge=new_edge)
    out: dict[str, Any] = {
        "sightings": per_robot,
        "sightings_settle_s": settle_s if settled else None,
        "sightings_counted_from": "the edge restarted or failed over: sightings from the fault on"
        if new_edge
        else "the same edge throughout: every sighting of the run",
    }
    if snap is None:
        out["sightings_note"] = "the edge did not answer after the robots froze: nothing to compare with"
    elif methods == {"held"}:
        out["sightings_lost"] = lost_total
    else:
        out["sightings_lost_measured"] = lost_total
        out["sightings_note"] = (
            "the edge's metrics have no sightings ledger rows (sightings/<robot>/floor) yet: "
            "sightings_lost stays null; sightings_lost_measured compares the robots' published seqs with "
            "the sightings messages the active edge received"
        )
        if "sightings" in snap:
            out["edge_sightings"] = snap["sightings"]
    return out


def _no_gaps(rig: ChaosRig) -> bool:
    """Whether the edge's ledger has no gap left (its repairs need the robots running: their caches
    answer them)."""
    snap = rig.metrics(timeout_s=0.3)
    rows = (snap or {}).get("sightings") or {}
    return snap is not None and all(
        int(row.get("missing", 0)) == 0 for row in rows.values() if isinstance(row, dict)
    )


def _frozen_snapshot(rig: ChaosRig) -> dict[str, Any] | None:
    """The edge's metrics taken while every live robot is stopped (SIGSTOP, then SIGCONT), stamped
    after the freeze where the edge answers in time."""
    live = [r for r in rig.robot_ids if rig.robot_alive(r)]
    for rid in live:
        rig.signal_robot(rid, signal.SIGSTOP)
        rig.truth.robots[rid].parked = True
    t_frozen = time.time_ns()
    rig.sleep(0.5)
    snap: dict[str, Any] | None = None

    def fresh() -> bool:
        nonlocal snap
        snap = rig.metrics()
        return snap is not None and int(snap.get("stamp_ns", 0)) > t_frozen + 300_000_000

    rig.wait(fresh, 4.0)
    for rid in live:
        rig.signal_robot(rid, signal.SIGCONT)
        rig.truth.robots[rid].parked = False
    return snap


def _per_robot(
    rig: ChaosRig, snap: dict[str, Any] | None, *, new_edge: bool
) -> tuple[dict[str, Any], int, set[str]]:
    """Each robot's published, seen and held sightings; the total lost and which counters told."""
    assert rig.monitor is not None
    per_robot: dict[str, Any] = {}
    lost_total, methods = 0, set()
    published_now = rig.monitor.sightings_max_seq
    for rid in rig.robot_ids:
        base = rig.sightings_at_fault.get(rid, 0) if new_edge else 0
        published = published_now.get(rid, 0) - base
        entry: dict[str, Any] = {
            "published": published,
            "published_before_fault": rig.sightings_at_fault.get(rid, 0),
            "seen_by_observer": rig.monitor.sightings_seen.get(rid, 0),
        }
        if snap is not None:
            held, method = edge_sightings(snap, rid, after_seq=base, up_to_seq=published_now.get(rid, 0))
            methods.add(method)
            entry["held"] = held
            entry["lost"] = max(0, published - held)
            if isinstance(edge := (snap.get("sightings") or {}).get(rid), dict):
                entry["edge"] = edge
            lost_total += entry["lost"]
        per_robot[rid] = entry
    return per_robot, lost_total, methods


__all__ = ["SIGHTINGS_SETTLE_S", "compare_sightings", "edge_sightings"]
