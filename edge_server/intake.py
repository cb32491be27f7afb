"""The sightings' way into the fused map: the evidence gate (edge_server.trust) decides whether one may
count, the ledger (edge_server.ledger) whether the edge holds it already, and what passes both is fused.
A sighting whose robot's token or first pose has not come yet waits in the gate. The ledger's gaps are
asked for again from the robots' caches (`ask_again`); what comes back arrives as sightings again.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

from edge_server.admission import Rejects
from edge_server.fleet_state import FleetState
from edge_server.ledger import SightingLedger
from edge_server.trust import EvidenceGate, Held
from shared.keys import Keys
from shared.messages import Sightings
from shared.transport import Inbox, Received

if TYPE_CHECKING:  # rerun loads only where a view is asked for
    from edge_server.rerun_view import RerunView

log = logging.getLogger(__name__)

RobotDisc = tuple[str, float, float, float]
"""(robot_id, x_m, y_m, radius_m) of an alive robot as of this pass's poses."""


class Fuses(Protocol):
    """The fused map's evidence input (edge_server.fusion.FusedMap)."""

    def integrate(
        self,
        s: Sightings,
        *,
        received_ns: int,
        ignore_hits_near: Sequence[tuple[float, float, float]] = (),
    ) -> None: ...


class FetchesHistory(Protocol):
    """The transport's repair of reliable subscriptions (shared.transport.Transport.fetch_history)."""

    def fetch_history(self, key: str, inbox: Inbox[Received], *, newest: int) -> None: ...


class SightingIntake:
    """Takes each sighting through the gate and the ledger into `fusion` (the module docstring)."""

    def __init__(
        self,
        state: FleetState,
        *,
        evidence: EvidenceGate,
        ledger: SightingLedger,
        fusion: Fuses,
        rejects: Rejects,
        view: RerunView | None = None,
    ) -> None:
        self._state = state
        self._evidence = evidence
        self._ledger = ledger
        self._fusion = fusion
        self._rejects = rejects
        self._view = view

    def take(self, held: Held, now: int, robots: Sequence[RobotDisc]) -> None:
        """Fuse one sighting if the evidence gate lets it count and the ledger has not taken it yet; one
        whose robot's token or first pose has not come waits (`EvidenceGate.hold`). `robots`: the alive
        robots, whose discs a sighting's hits are not evidence of."""
        msg, rid = held.sightings, held.sightings.robot_id
        rec = self._state.registry.peek(rid)
        why = self._evidence.check(msg, present=rec is not None and rec.alive, now_ns=now)
        if why is not None:
            if self._evidence.waits(why, held, now):
                pushed = self._evidence.hold(replace(held, why=why))
                if pushed is not None:
                    self._rejects.on_reject(
                        "sightings", pushed.why, detail=f"robot {pushed.sightings.robot_id!r}"
                    )
                return
            self._rejects.on_reject("sightings", why, detail=f"robot {rid!r} seq {msg.seq}")
            return
        # its age on the edge's clock (the robot's clock offset corrects the stamp)
        age_ns = held.received_ns - (msg.stamp_ns + self._state.offset_ns(rid))
        if not self._ledger.admit(rid, msg.seq, msg.stamp_ns, age_ns=age_ns, run_ns=msg.run_ns):
            return  # a copy: a replayed history, or a robot that sent it twice
        self._evidence.took(rid)
        # A late one (recovered after an outage) counts as fresh evidence: its decay starts now.
        others = [(x, y, r_m) for r, x, y, r_m in robots if r != rid]
        with np.errstate(invalid="ignore", over="ignore"):  # far-off beam ends: cast, then dropped
            self._fusion.integrate(msg, received_ns=held.received_ns, ignore_hits_near=others)
        if self._view is not None:
            self._view.log_sightings(rid, np.asarray(msg.hits, dtype=float).reshape(-1, 2), stamp_ns=now)


class SightingRepair:
    """Asks the robots' caches again for the sightings the ledger still misses (edge_server.ledger:
    zenoh-ext's subscriber can drop older samples it gets after a newer one); they come back into
    `inbox`, and the ledger takes each once."""

    def __init__(
        self, ledger: SightingLedger, transport: FetchesHistory, keys: Keys, inbox: Inbox[Received]
    ) -> None:
        self._ledger = ledger
        self._transport = transport
        self._keys = keys
        self._inbox = inbox

    def ask_again(self, now: int) -> None:
        for rid, newest in self._ledger.repairs_due(now):
            log.info("%s: asking its cache for its last %d sightings (some are missing)", rid, newest)
            try:
                self._transport.fetch_history(self._keys.sightings(rid), self._inbox, newest=newest)
            except Exception as err:  # a closing session: counted as a try; a later gap tries again
                log.warning("%s: cannot ask its cache for its sightings: %s", rid, err)


__all__ = ["RobotDisc", "SightingIntake", "SightingRepair"]
