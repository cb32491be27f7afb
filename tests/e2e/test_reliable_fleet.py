"""No lost sightings end to end: sightings made while the edge is down are integrated after it restarts."""

from __future__ import annotations

import signal
import time

import pytest

from shared.codec import DecodeError, decode_for_key
from shared.messages import Sightings
from shared.transport import Inbox, Received
from tests.support.fleet import KEYS, STARTUP_S, Fleet, wait_for

pytestmark = pytest.mark.timeout(90)


# --- in memory ----------------------------------------------------------------------------------------


# --- real Zenoh sessions --------------------------------------------------------------------------------


# --- end to end -----------------------------------------------------------------------------------------


def _seqs(samples: list[Received]) -> list[int]:
    out = []
    for s in samples:
        try:
            msg = decode_for_key(s.key, s.payload)
        except DecodeError:
            continue
        if isinstance(msg, Sightings):
            out.append(msg.seq)
    return out


@pytest.mark.timeout(180)
def test_sightings_made_while_the_edge_is_down_are_integrated_after_it_restarts(fleet: Fleet) -> None:
    """Robot a stands in view of the hidden crate and keeps sending sightings (hit refreshes and
    keep-alive free space) while the edge is SIGKILLed; the restarted edge integrates every one of them."""
    fleet.start_router()
    watch = fleet.session()
    sent: Inbox[Received] = Inbox()
    watch.subscribe(KEYS.sightings("a"), sent)  # a plain subscriber: what a put, live
    edge = fleet.start_edge("--no-tasks")
    fleet.start_robots("a", "b")
    fleet.wait_edge(watch, alive=("a", "b"))

    def row_a() -> dict[str, int] | None:
        snap = fleet.metrics(watch)
        return None if snap is None else snap.get("sightings", {}).get("a")

    wait_for(lambda: (r := row_a()) is not None and r["highest_seq"] >= 2, STARTUP_S, "a's sightings")
    fleet.kill(edge, signal.SIGKILL)
    sent.drain()
    outage_s = 5.0
    time.sleep(outage_s)
    during = sorted(_seqs(sent.drain()))
    assert len(during) >= 2, f"a made {len(during)} sightings in {outage_s} s"

    fleet.start_edge("--no-tasks")

    def caught_up() -> dict[str, int] | None:
        fleet.check_alive(*(p for p in fleet.procs if p.popen is not edge.popen))
        r = row_a()
        return r if r is not None and r["contiguous_seq"] >= during[-1] else None

    row = wait_for(caught_up, STARTUP_S, f"the restarted edge to take a's sightings up to {during[-1]}")
    assert row["first_seq"] <= during[0], row  # the history reaches back before the outage
    assert row["missing"] == 0 and row["lost"] == 0, row
    snap = fleet.metrics(watch)
    assert snap is not None
    assert snap["sightings_recovered"] >= len(during), snap["sightings"]
    wait_for(
        lambda: (s := fleet.metrics(watch)) is not None and s["fleet"]["discovered_obstacles"] >= 1,
        10.0,
        "the crate in the restarted edge's map",
    )
