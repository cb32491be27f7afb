"""The garbage-collector helpers, now in `shared.host` with the rest of the host tuning (named here for
the callers that still import them from this module)."""

from shared.host import PauseWatch, freeze_startup_heap, watch_pauses

__all__ = ["PauseWatch", "freeze_startup_heap", "watch_pauses"]
