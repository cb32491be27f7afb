"""The garbage-collector helpers the long-running processes use (shared.host)."""

from __future__ import annotations

import gc

from shared.host import PauseWatch, freeze_startup_heap


def test_freezing_exempts_the_startup_heap_from_collections() -> None:
    try:
        frozen = freeze_startup_heap()
        assert frozen == gc.get_freeze_count() > 1000  # the test process's imports and objects
        assert len(gc.get_objects(generation=2)) < frozen  # full collections no longer walk them
    finally:
        gc.unfreeze()
    assert gc.get_freeze_count() == 0


def test_the_pause_watch_sees_every_collection_until_closed() -> None:
    watch = PauseWatch(log_over_s=0.0)
    try:
        gc.collect()
        gc.collect()
        assert watch.collections >= 2 and watch.max_pause_s > 0.0
    finally:
        watch.close()
    seen = watch.collections
    gc.collect()
    assert watch.collections == seen  # unhooked
    watch.close()  # twice is harmless
