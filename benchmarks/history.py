"""`edgefleet bench history`: how often zenoh-ext's history misses samples, and whether the edge's repair
(`Transport.fetch_history`, edge_server.ledger) gets them back.

One publisher puts numbered samples at `--rate-hz` into a reliable publisher's cache (large enough to
hold the whole run) on a router on loopback. Each trial opens a new client session, as a restarted edge
does, subscribes reliably and collects for `--collect-s`: every sample from 0 on should arrive (the
history, then the live ones). A trial that misses some asks the publisher's cache for them with
`fetch_history`, as the edge's ledger does, and counts what is still missing after that. Exit status 1
when the repair left any sample missing: that is the check; the misses themselves are zenoh-ext's.
`--no-history` subscribes without history (and recovery), so every trial misses what was put before it and the repair
has all of it to fetch (the repair path, checked every trial).
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import platform
import threading
import time
from typing import Any

from tqdm import tqdm

from edgefleet.procs import free_port
from shared.transport import ConnectionConfig, Inbox, Received, ZenohTransport, open_transport

log = logging.getLogger(__name__)

KEY = "edgefleet/bench/robot/r1/sightings"
HISTORY = 65_536  # the publisher's cache: the whole run


def _numbers(inbox: Inbox[Received]) -> list[int]:
    return [int(r.payload) for r in inbox.drain()]


class _Publisher:
    def __init__(self, transport: ZenohTransport, rate_hz: float) -> None:
        self.pub = transport.reliable_publisher(KEY, history=HISTORY)
        self.period_s = 1.0 / rate_hz
        self.n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-history-pub", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set() and self.n < HISTORY:
            self.pub.put(str(self.n).encode())
            self.n += 1
            next_t += self.period_s
            self._stop.wait(max(0.0, next_t - time.perf_counter()))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def _trial(endpoint: str, collect_s: float, repair_s: float, *, history: bool) -> dict[str, Any]:
    edge = open_transport(ConnectionConfig(connect=(endpoint,), lease_s=1.0))
    try:
        inbox: Inbox[Received] = Inbox(maxlen=HISTORY)
        # without history, without recovery too: its heartbeat queries would fetch the history itself
        edge.subscribe_reliable("edgefleet/bench/robot/*/sightings", inbox, history=history, recovery=history)
        time.sleep(collect_s)
        got = _numbers(inbox)
        if not got:
            return {"delivered": 0, "first": None, "missed": None, "after_repair": None}
        top = max(got)
        missed = sorted(set(range(top + 1)) - set(got))
        after = missed
        if missed:
            edge.fetch_history(KEY, inbox, newest=top + 1 + 16)
            time.sleep(repair_s)
            after = sorted(set(missed) - set(_numbers(inbox)))
        return {
            "delivered": len(got),
            "first": got[0],
            "missed": len(missed),
            "out_of_order": sum(1 for a, b in itertools.pairwise(got) if b < a),
            "after_repair": len(after),
        }
    finally:
        edge.close()


def run(args: argparse.Namespace) -> int:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_transport(ConnectionConfig(mode="router", listen=(endpoint,)))
    robot = open_transport(ConnectionConfig(connect=(endpoint,), lease_s=1.0))
    pub = _Publisher(robot, args.rate_hz)
    trials: list[dict[str, Any]] = []
    try:
        time.sleep(0.5)
        for _ in tqdm(range(args.trials), desc="trials", unit="trial", disable=args.quiet):
            trials.append(_trial(endpoint, args.collect_s, args.repair_s, history=not args.no_history))
            time.sleep(args.gap_s)
    finally:
        pub.stop()
        robot.close()
        router.close()
    missed = [t for t in trials if t["missed"]]
    unrepaired = [t for t in trials if t["after_repair"]]
    empty = [t for t in trials if t["delivered"] == 0]
    result = {
        "benchmark": "history",
        "host": platform.node(),
        "settings": {
            "trials": args.trials,
            "rate_hz": args.rate_hz,
            "collect_s": args.collect_s,
            "repair_s": args.repair_s,
            "history": not args.no_history,
        },
        "trials_missing_samples": len(missed),
        "samples_missed": sum(t["missed"] for t in missed),
        "trials_still_missing_after_repair": len(unrepaired),
        "trials_with_nothing_delivered": len(empty),
        "trials": trials,
    }
    print(
        f"zenoh-ext history to a new subscriber, {args.trials} trials at {args.rate_hz:g} Hz: "
        f"{len(missed)} trial(s) missed samples ({result['samples_missed']} in all); after fetch_history: "
        f"{len(unrepaired)} still missing; {len(empty)} got nothing"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 1 if unrepaired or empty else 0
