"""`edgefleet bench fleet`'s own pose subscriber (`PoseWatch`): where a watched robot's lost poses went
missing, and how a pose's age splits at the router (benchmarks.fleet)."""

from __future__ import annotations

import threading

from edge_server.metric_stats import Histogram, counts_between
from shared.codec import DecodeError, decode
from shared.keys import Keys
from shared.messages import Pose
from shared.transport import Inbox, Received, ZenohTransport

_AGE_PARTS = ("here", "to_router", "from_router")


def ms(value: float | None) -> float | None:
    """Seconds as milliseconds; None stays None."""
    return None if value is None else 1e3 * value


class PoseWatch:
    """This benchmark's own subscriber to the poses of a sample of the robots (`robot_ids`; every tenth:
    decoding every pose here would take CPU from the processes it measures), drained by a thread: how
    many poses of each arrived here. A lost pose of a watched robot that arrived
    here and not at the edge was lost between the router and the edge; one that arrived at neither,
    before the router.

    It also times the poses, one host clock for all: their age here (receipt − stamp), and that age
    split at the router by the timestamp the router gives each sample (robot → router, router → here).
    This process runs at normal priority with little else to do, so its receipts show what any
    ordinary subscriber would see; a tail the edge shows and this subscriber does not is the edge's own.
    """

    def __init__(self, transport: ZenohTransport, keys: Keys, robot_ids: list[str]) -> None:
        self.inbox: Inbox[Received] = Inbox(maxlen=500_000)
        self.robot_ids = list(robot_ids)
        self.seen: dict[str, int] = {}
        self.ages = {part: Histogram() for part in _AGE_PARTS}
        self._lock = threading.Lock()  # drain() runs on the thread and on the caller's
        self.handles = [
            transport.subscribe(keys.pose(rid), self.inbox, router_stamps=True) for rid in self.robot_ids
        ]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pose-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self.drain()

    def drain(self) -> None:
        with self._lock:
            self._take(self.inbox.drain())

    def _take(self, samples: list[Received]) -> None:
        for sample in samples:
            try:
                pose = decode(sample.payload, expected=Pose)
            except DecodeError:
                continue
            self.seen[pose.robot_id] = self.seen.get(pose.robot_id, 0) + 1
            self.ages["here"].add((sample.received_ns - pose.stamp_ns) / 1e9)
            if sample.routed_ns is not None:
                self.ages["to_router"].add((sample.routed_ns - pose.stamp_ns) / 1e9)
                self.ages["from_router"].add((sample.received_ns - sample.routed_ns) / 1e9)

    def snapshot(self) -> dict[str, list[list[int]]]:
        """The age histograms' counts now: a mark to measure a window from (`age_report`)."""
        self.drain()
        with self._lock:
            return {part: h.counts() for part, h in self.ages.items()}

    def age_report(self, mark: dict[str, list[list[int]]]) -> dict[str, float | None]:
        """p50 and p99 (ms) of each age part over the poses taken since `mark`."""
        now = self.snapshot()
        out: dict[str, float | None] = {}
        for part in _AGE_PARTS:
            counts = counts_between(mark[part], now[part])
            for p in (50, 99):
                out[f"watch_age_{part}_p{p}_ms"] = ms(
                    Histogram.percentile_of(counts, p, self.ages[part].bin_s)
                )
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for handle in self.handles:
            handle.close()
        self.drain()


__all__ = ["PoseWatch", "ms"]
