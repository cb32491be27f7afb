"""The other robots one robot knows of (id, position, radius, when last heard of), kept as arrays.

A robot of a big fleet hears of every other robot every tick (from their poses or from the edge's
FleetView), but only the few within sensor reach matter to it. Keeping them as (M, 3) rows lets one
numpy step forget the stale ones and pick the near ones, where a Python loop over M entries per tick
took a large share of a robot's tick in a 100-robot fleet (the load test, docs/benchmarks/fleet.md).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class FleetSnapshot:
    """Every robot of one FleetView: `ids` (M,) and `xyr` (M, 3) rows (x_m, y_m, radius_m), read-only;
    `index`: id -> row. Made once per received view and shared by every agent of a process."""

    ids: tuple[str, ...]
    xyr: FloatArray
    index: dict[str, int]

    @classmethod
    def of(cls, robots: list[tuple[str, float, float, float]]) -> FleetSnapshot:
        """From (robot_id, x_m, y_m, radius_m) entries; a repeated id keeps its last entry."""
        index = {rid: k for k, (rid, *_) in enumerate(robots)}
        if len(index) < len(robots):  # keep each id's last row only
            robots = [robots[k] for k in sorted(index.values())]
            index = {rid: k for k, (rid, *_) in enumerate(robots)}
        xyr = np.array([(x, y, r) for _, x, y, r in robots], dtype=np.float64).reshape(-1, 3)
        xyr.flags.writeable = False
        return cls(tuple(rid for rid, *_ in robots), xyr, index)


@dataclass(frozen=True)
class OtherRobot:
    """What a robot knows of another: where it is (m, map frame), its radius, and when it was last heard
    of (ns, the tick clock)."""

    x_m: float
    y_m: float
    radius_m: float
    seen_ns: int


class OtherRobots:
    """The other robots heard of in the last `max_age_ns` (never `own_id`): ids, (M, 3) rows (x_m, y_m,
    radius_m) and the tick time each was last heard of. A robot not heard of for longer is forgotten.

    Read it as a mapping id -> `OtherRobot` (`len`, `in`, iteration, `[id]`)."""

    def __init__(self, own_id: str, *, max_age_ns: int) -> None:
        self.own_id = own_id
        self.max_age_ns = max_age_ns
        self._ids: list[str] = []
        self._index_cache: dict[str, int] | None = None
        self._xyr: FloatArray = np.zeros((0, 3))
        self._seen: IntArray = np.zeros(0, dtype=np.int64)
        # the ids of the view every known robot came from (None: some came from elsewhere), which lets
        # the next view with the same ids skip looking for robots it leaves out
        self._ids_from: tuple[str, ...] | None = None
        self._oldest_ns: int | None = None  # the earliest time in `_seen` (None: no robots)

    # --- news -------------------------------------------------------------------------------------------

    def take_view(self, view: FleetSnapshot, seen_ns: int) -> None:
        """Every robot of `view` (but this one) heard of at `seen_ns`; a robot missing from it keeps its
        last position until it is stale."""
        own = view.index.get(self.own_id)
        if self._ids_from is not None and (self._ids_from is view.ids or self._ids_from == view.ids):
            keep = []  # every robot known came from a view of these very robots
        else:
            keep = [i for i in self._ids if i not in view.index]  # usually none
        if own is None:
            ids, xyr = list(view.ids), np.array(view.xyr)
        else:
            ids = [*view.ids[:own], *view.ids[own + 1 :]]
            xyr = np.concatenate((view.xyr[:own], view.xyr[own + 1 :]))  # np.delete's overhead is 5x
        seen = np.full(len(ids), seen_ns, dtype=np.int64)
        if keep:
            rows = [self._index[i] for i in keep]
            ids += keep
            xyr = np.concatenate([xyr, self._xyr[rows]])
            seen = np.concatenate([seen, self._seen[rows]])
        self._set(ids, xyr, seen, oldest_ns=None if keep else seen_ns)
        self._ids_from = None if keep else view.ids

    def take_poses(self, poses: dict[str, tuple[float, float, float]], seen_ns: int) -> None:
        """Robots heard of at `seen_ns` by their own poses: id -> (x_m, y_m, radius_m)."""
        poses = {i: p for i, p in poses.items() if i != self.own_id}
        if not poses:
            return
        new = [i for i in poses if i not in self._index]
        if new:
            self._ids_from = None  # robots no view has named are known now
            self._set(
                self._ids + new,
                np.concatenate([self._xyr, np.zeros((len(new), 3))]),
                np.concatenate([self._seen, np.zeros(len(new), dtype=np.int64)]),
            )
        rows = [self._index[i] for i in poses]
        self._xyr[rows] = list(poses.values())
        self._seen[rows] = seen_ns
        self._oldest_ns = int(self._seen.min())

    def _set(self, ids: list[str], xyr: FloatArray, seen: IntArray, *, oldest_ns: int | None = None) -> None:
        """Replace the rows; `oldest_ns`: min(seen) when the caller knows it."""
        self._ids, self._xyr, self._seen = ids, xyr, seen
        if oldest_ns is None and len(seen):
            oldest_ns = int(seen.min())
        self._oldest_ns = oldest_ns if len(seen) else None
        self._index_cache = None  # made when first asked for: most ticks never ask

    @property
    def _index(self) -> dict[str, int]:
        """id -> row."""
        if self._index_cache is None:
            self._index_cache = {rid: k for k, rid in enumerate(self._ids)}
        return self._index_cache

    # --- queries ----------------------------------------------------------------------------------------

    def forget_stale(self, now_ns: int) -> None:
        """Drop the robots not heard of for more than `max_age_ns` before `now_ns`."""
        if self._oldest_ns is None or now_ns - self._oldest_ns <= self.max_age_ns:
            return  # none is stale (a tick's usual case, decided without touching the arrays)
        fresh = now_ns - self._seen <= self.max_age_ns
        if not fresh.all():
            rows = np.flatnonzero(fresh)
            self._set([self._ids[k] for k in rows], self._xyr[rows], self._seen[rows])

    def rows(self, now_ns: int) -> FloatArray:
        """(M, 3) rows (x_m, y_m, radius_m) of the robots heard of recently (stale ones are forgotten)."""
        self.forget_stale(now_ns)
        return self._xyr

    def within(self, x_m: float, y_m: float, reach_m: float, now_ns: int) -> FloatArray:
        """(K, 3) rows of the fresh robots whose footprint comes within `reach_m` of (x_m, y_m)."""
        xyr = self.rows(now_ns)
        dx, dy = xyr[:, 0] - x_m, xyr[:, 1] - y_m
        return xyr[dx * dx + dy * dy <= (reach_m + xyr[:, 2]) ** 2]

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, robot_id: object) -> bool:
        return robot_id in self._index

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._ids))

    def __getitem__(self, robot_id: str) -> OtherRobot:
        k = self._index[robot_id]
        x, y, r = (float(v) for v in self._xyr[k])
        return OtherRobot(x, y, r, int(self._seen[k]))


__all__ = ["FleetSnapshot", "OtherRobot", "OtherRobots"]
