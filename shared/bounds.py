"""What a receiver accepts: the fixed limits of the wire schemas and the bounds that depend on the
receiver (its map, its clock, its longest lease), in force while it decodes.

The schemas (shared.messages) state their fixed limits as msgspec `Meta` constraints (integers within
int64, coordinates within ±`MAX_COORD_M`, every list and string bounded) and check the rest in
`__post_init__`: cross-field rules, and the receiver's `Bounds`, which `shared.codec.decode` puts in
force for the one call (a context variable, so concurrent decoders on other threads keep their own).
A message built in code is checked against the default `Bounds()`: only the lease limit applies then.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Annotated, Final

from msgspec import Meta

INT64_MAX: Final = 2**63 - 1
INT64_MIN: Final = -(2**63)
MAX_COORD_M: Final = 1e6
"""Any coordinate beyond ±1000 km is garbage whatever the map (and would overflow grid casts)."""
DEFAULT_MAX_LEASE_S: Final = 120.0
"""The longest route lease a robot accepts unless configured otherwise."""
MAX_TERM_AHEAD_S: Final = 30.0
"""A route term (an edge's start, ms on its clock) further ahead of the receiver's clock is a forgery."""

MAX_WAYPOINTS: Final = 10_000
MAX_SIGHTING_POINTS: Final = 4096
"""Limit on `Sightings.hits` and on `Sightings.free_ends`, each."""
MAX_SCAN_BEAMS: Final = 4096
"""Limit on `Scan.ranges_m`."""
MAX_MAP_CELLS: Final = 1 << 20
"""Limit on a map's width·height and on the number of cells in a delta."""
MAX_FLEET_ROBOTS: Final = 4096
"""Limit on `FleetView.robots`."""
MAX_ID_CHARS: Final = 64
"""Limit on robot and goal ids (shared.keys.MAX_NAME_CHARS)."""
MAX_TEXT_CHARS: Final = 1024
"""Limit on free text (`Status.error`)."""

# the fixed limits as types
Int64 = Annotated[int, Meta(ge=INT64_MIN, le=INT64_MAX)]
NonNegInt = Annotated[int, Meta(ge=0, le=INT64_MAX)]
"""A count, a sequence number or a stamp (ns): non-negative, within int64."""
NoneOrNonNegInt = Annotated[int, Meta(ge=-1, le=INT64_MAX)]
"""As `NonNegInt`, with -1 for "none (yet)"."""
Coord = Annotated[float, Meta(ge=-MAX_COORD_M, le=MAX_COORD_M)]
"""A coordinate in the map frame (m); the bounds also refuse NaN and ±inf."""
FLOAT_MAX: Final = sys.float_info.max
Finite = Annotated[float, Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)]
"""Any finite float (the bounds refuse NaN and ±inf)."""
NonNegFinite = Annotated[float, Meta(ge=0.0, le=FLOAT_MAX)]
Point = tuple[Coord, Coord]
IdText = Annotated[str, Meta(max_length=MAX_ID_CHARS)]
FreeText = Annotated[str, Meta(max_length=MAX_TEXT_CHARS)]


class BoundsError(ValueError):
    """A value outside what the receiver accepts, raised from a schema's `__post_init__`.

    `reason` is a `shared.codec.REASONS` category, `field` the offending field relative to the message
    (``lease_s``, ``hits[3]``); the codec joins it to the message's own path.
    """

    def __init__(self, reason: str, message: str, field: str) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message
        self.field = field


@dataclass(frozen=True, kw_only=True)
class Bounds:
    """The receiver's bounds (module docstring). Times in ns on the receiver's clock.

    area_m: (x0, y0, x1, y1) the receiver's map; every coordinate must lie within it, `margin_m` around
    (None: only the fixed ±`MAX_COORD_M`). now_ns: the receiver's clock at receipt; a stamp, moved onto
    that clock by `clock_offset_ns` (receiver clock − sender clock), must lie within `stamp_past_s`
    before it and `stamp_future_s` after it (None: stamps unchecked). max_lease_s: the longest route
    lease taken.
    """

    area_m: tuple[float, float, float, float] | None = None
    margin_m: float = 10.0
    now_ns: int | None = None
    clock_offset_ns: int = 0
    stamp_past_s: float = 600.0
    stamp_future_s: float = 30.0
    max_lease_s: float = DEFAULT_MAX_LEASE_S

    def __post_init__(self) -> None:
        for name in ("margin_m", "stamp_past_s", "stamp_future_s", "max_lease_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        if self.area_m is not None:
            x0, y0, x1, y1 = self.area_m
            if not (all(map(math.isfinite, self.area_m)) and x0 <= x1 and y0 <= y1):
                raise ValueError(
                    f"area_m must be finite (x0, y0, x1, y1) with x0 <= x1, y0 <= y1: {self.area_m}"
                )

    # ---- the checks the schemas call ------------------------------------------------------------------
    def check_stamp(self, stamp_ns: int, field: str = "stamp_ns", *, offset_ns: int | None = None) -> None:
        """Raise BoundsError "bad_stamp" when `stamp_ns` (sender's clock) is not near the receiver's now."""
        if self.now_ns is None:
            return
        at_ns = stamp_ns + (self.clock_offset_ns if offset_ns is None else offset_ns)
        early_ns = self.now_ns - int(self.stamp_past_s * 1e9)
        late_ns = self.now_ns + int(self.stamp_future_s * 1e9)
        if not early_ns <= at_ns <= late_ns:
            raise BoundsError(
                "bad_stamp",
                f"{field} {stamp_ns} is {(at_ns - self.now_ns) / 1e9:+.3g} s from the receiver's clock "
                f"(accepted: -{self.stamp_past_s:g} s to +{self.stamp_future_s:g} s)",
                field,
            )

    def check_point(self, x_m: float, y_m: float, field: str) -> None:
        """Raise BoundsError "out_of_range" when (x_m, y_m) lies beyond the map plus the margin."""
        if self.area_m is None:
            return
        x0, y0, x1, y1 = self.area_m
        m = self.margin_m
        if not (x0 - m <= x_m <= x1 + m and y0 - m <= y_m <= y1 + m):
            raise BoundsError(
                "out_of_range",
                f"({x_m:.6g}, {y_m:.6g}) lies beyond the map [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] "
                f"plus {m:g} m",
                field,
            )

    def check_points(self, points: Sequence[tuple[float, float]], field: str) -> None:
        """`check_point` for every point; the first outside is named (``hits[3]``)."""
        if self.area_m is None or not points:
            return
        x0, y0, x1, y1 = self.area_m
        m = self.margin_m
        xs = [p[0] for p in points]
        ys = [p[1] for p in points]
        if x0 - m <= min(xs) and max(xs) <= x1 + m and y0 - m <= min(ys) and max(ys) <= y1 + m:
            return  # fast path; locate the culprit only when there is one
        for i, (x, y) in enumerate(points):
            self.check_point(x, y, f"{field}[{i}]")

    def check_lease(self, lease_s: float, field: str = "lease_s") -> None:
        """Raise BoundsError "out_of_range" for a lease longer than `max_lease_s`."""
        if lease_s > self.max_lease_s:
            raise BoundsError(
                "out_of_range", f"{field} must be <= {self.max_lease_s:g} s, got {lease_s:.6g}", field
            )


_DEFAULT: Final = Bounds()
_IN_FORCE: contextvars.ContextVar[Bounds] = contextvars.ContextVar("edgefleet_bounds", default=_DEFAULT)


def in_force() -> Bounds:
    """The bounds the current decode runs under (the defaults outside one)."""
    return _IN_FORCE.get()


@contextlib.contextmanager
def bounds_in_force(bounds: Bounds | None) -> Iterator[None]:
    """Put `bounds` in force in this thread for the body (None: the defaults)."""
    token = _IN_FORCE.set(_DEFAULT if bounds is None else bounds)
    try:
        yield
    finally:
        _IN_FORCE.reset(token)


__all__ = [
    "DEFAULT_MAX_LEASE_S",
    "INT64_MAX",
    "INT64_MIN",
    "MAX_COORD_M",
    "MAX_FLEET_ROBOTS",
    "MAX_ID_CHARS",
    "MAX_MAP_CELLS",
    "MAX_SCAN_BEAMS",
    "MAX_SIGHTING_POINTS",
    "MAX_TERM_AHEAD_S",
    "MAX_TEXT_CHARS",
    "MAX_WAYPOINTS",
    "Bounds",
    "BoundsError",
    "Coord",
    "Finite",
    "FreeText",
    "IdText",
    "Int64",
    "NonNegFinite",
    "NonNegInt",
    "NoneOrNonNegInt",
    "Point",
    "bounds_in_force",
    "in_force",
]
