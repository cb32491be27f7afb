"""What an emulated link does (`LinkProfile`): delay, jitter, bandwidth and the schedule of its cuts."""

from __future__ import annotations

import heapq
import random
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class LinkProfile:
    """What the emulated link does. Times relative to the proxy's start; delays are one-way, per direction.

    `jitter_ms` is per chunk: the half-width of a uniform distribution around `delay_ms`, or the standard
    deviation of a normal one (the total delay is clamped at 0). `bandwidth_kbps` (1000 bit/s) is None
    for unlimited. `cuts` are (start_s, duration_s); random cuts start after exponential gaps of mean
    `random_cut_mean_interval_s` (counted from the end of the previous random cut) and last
    `random_cut_duration_s`.
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    jitter_distribution: Literal["uniform", "normal"] = "uniform"
    bandwidth_kbps: float | None = None
    cuts: tuple[tuple[float, float], ...] = ()
    random_cut_mean_interval_s: float | None = None
    random_cut_duration_s: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.delay_ms < 0 or self.jitter_ms < 0:
            raise ValueError("delay_ms and jitter_ms must be >= 0")
        if self.bandwidth_kbps is not None and self.bandwidth_kbps <= 0:
            raise ValueError("bandwidth_kbps must be > 0 (None for unlimited)")
        if any(start < 0 or duration <= 0 for start, duration in self.cuts):
            raise ValueError("cuts need start_s >= 0 and duration_s > 0")
        if self.random_cut_mean_interval_s is not None and self.random_cut_mean_interval_s <= 0:
            raise ValueError("random_cut_mean_interval_s must be > 0")
        if self.random_cut_duration_s <= 0:
            raise ValueError("random_cut_duration_s must be > 0")

    def iter_cuts(self) -> Iterator[tuple[float, float]]:
        """Every cut as (start_s, duration_s) in start order: the set ones merged with the random ones
        (endless when random cuts are on). The same seed gives the same schedule."""
        fixed = iter(sorted(self.cuts))
        if self.random_cut_mean_interval_s is None:
            return fixed
        return heapq.merge(fixed, self._random_cuts(self.random_cut_mean_interval_s))

    def _random_cuts(self, mean_interval_s: float) -> Iterator[tuple[float, float]]:
        rng = random.Random(f"cuts:{self.seed}")
        t_s = 0.0
        while True:
            t_s += rng.expovariate(1.0 / mean_interval_s)
            yield (t_s, self.random_cut_duration_s)
            t_s += self.random_cut_duration_s
