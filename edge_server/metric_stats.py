"""The distributions the edge's metrics keep: the newest samples of a quantity (`SampleWindow`), with
numpy's percentiles without its fixed cost (`sorted_percentile`), and every sample ever in bins
(`Histogram`, `counts_between`). Re-exported by edge_server.metrics."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

PERCENTILES = (50, 90, 99)


class SampleWindow:
    """The newest `max_samples` float samples, with percentiles over them. The samples sit in a numpy
    ring, so a snapshot copies them in one go (converting a deque of 2048 floats cost 0.1 ms a window,
    most of a 50-robot snapshot's time on the edge's loop)."""

    def __init__(self, max_samples: int = 2048) -> None:
        if max_samples < 1:
            raise ValueError(f"max_samples must be at least 1, got {max_samples}")
        self._ring = np.empty(max_samples, dtype=np.float64)
        self._next = 0  # where the next sample goes
        self._filled = 0
        self.count = 0
        """Samples ever added (also those the window has dropped)."""

    def add(self, value: float) -> None:
        self._ring[self._next] = value
        self._next = (self._next + 1) % len(self._ring)
        self._filled = min(self._filled + 1, len(self._ring))
        self.count += 1

    def __len__(self) -> int:
        return self._filled

    def samples(self) -> npt.NDArray[np.float64]:
        """The samples in the window, oldest first (a copy)."""
        if self._filled < len(self._ring):
            return self._ring[: self._filled].copy()
        return np.concatenate([self._ring[self._next :], self._ring[: self._next]])

    def stats(self) -> dict[str, Any]:
        """{"count", "window", "p50", "p90", "p99", "max", "mean"}: count ever added, samples in the
        window, and statistics over the window (None when it is empty)."""
        out: dict[str, Any] = {"count": self.count, "window": self._filled}
        if not self._filled:
            out.update({f"p{p}": None for p in PERCENTILES} | {"max": None, "mean": None})
            return out
        arr = self.samples()
        out["mean"] = float(arr.mean())
        arr.sort()
        for p in PERCENTILES:
            out[f"p{p}"] = sorted_percentile(arr, p)
        out["max"] = float(arr[-1])
        return out


def sorted_percentile(arr: npt.NDArray[np.float64], p: float) -> float:
    """The p-th percentile (0-100) of the sorted, non-empty `arr`, bit for bit `np.percentile`'s
    (method "linear"), without its general machinery: a snapshot takes three of every robot's window,
    and np.percentile's fixed cost was most of that."""
    n = len(arr)
    q = p / 100.0 * (n - 1)
    lo = math.floor(q)
    hi = min(lo + 1, n - 1)
    t = q - lo
    a, b = float(arr[lo]), float(arr[hi])
    d = b - a
    # numpy's lerp: from the nearer end, so the result is monotonic in t and exact at both ends
    return b - d * (1.0 - t) if t >= 0.5 else a + d * t


class Histogram:
    """Every sample ever added, counted in bins of `bin_s` from 0 (a negative sample counts in the first
    bin, one of `max_s` or more in the last): bounded memory, and the percentiles of any interval from
    the difference of its counts at the interval's two ends (`percentile_of`), where a `SampleWindow`
    only holds its newest samples."""

    def __init__(self, *, bin_s: float = 0.0005, max_s: float = 10.0) -> None:
        if not (math.isfinite(bin_s) and math.isfinite(max_s) and 0 < bin_s < max_s):
            raise ValueError(f"need 0 < bin_s < max_s, got {bin_s}, {max_s}")
        self.bin_s = float(bin_s)
        self.last_bin = math.ceil(max_s / bin_s)
        self._counts: dict[int, int] = {}

    def add(self, value_s: float) -> None:
        b = min(max(int(value_s / self.bin_s), 0), self.last_bin) if math.isfinite(value_s) else self.last_bin
        self._counts[b] = self._counts.get(b, 0) + 1

    def counts(self) -> list[list[int]]:
        """[bin, count] of every non-empty bin, by bin (bin b holds [b·bin_s, (b + 1)·bin_s))."""
        return [[b, n] for b, n in sorted(self._counts.items())]

    @staticmethod
    def percentile_of(counts: Iterable[Sequence[int]], p: float, bin_s: float) -> float | None:
        """The p-th percentile (0-100) of the samples `counts` ([bin, count] pairs) hold, as the upper
        edge of its bin (at most `bin_s` above the sample); None when they hold none."""
        pairs = sorted((int(b), int(n)) for b, n in counts if n > 0)
        total = sum(n for _, n in pairs)
        if not total:
            return None
        rank = max(1, math.ceil(p / 100.0 * total))  # the rank-th smallest sample
        seen = 0
        for b, n in pairs:
            seen += n
            if seen >= rank:
                return (b + 1) * bin_s
        return (pairs[-1][0] + 1) * bin_s


def counts_between(before: Iterable[Sequence[int]], after: Iterable[Sequence[int]]) -> list[list[int]]:
    """The [bin, count] pairs of the samples a `Histogram` gained from snapshot `before` to `after`."""
    old = {int(b): int(n) for b, n in before}
    return [[int(b), int(n) - old.get(int(b), 0)] for b, n in after if int(n) > old.get(int(b), 0)]


__all__ = ["PERCENTILES", "Histogram", "SampleWindow", "counts_between", "sorted_percentile"]
