"""When the loop's periodic tasks are due: each task, by name, runs at most once a period, on the edge's
clock."""

from __future__ import annotations


class Schedule:
    """The next time each named periodic task is due (ns on the edge's clock; 0 before it first ran)."""

    def __init__(self) -> None:
        self._next: dict[str, int] = {}

    def due(self, what: str, now: int, period_s: float) -> bool:
        """Whether task `what` is due at `now` (ns); if so, it is next due `period_s` on."""
        if now >= self._next.get(what, 0):
            self._next[what] = now + int(period_s * 1e9)
            return True
        return False


__all__ = ["Schedule"]
