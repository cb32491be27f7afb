"""Shared fixtures: `fleet`, the end-to-end harness of real router, edge and robot processes
(tests/fleet.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.fleet import Fleet, running_fleet


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Fleet]:
    """A `Fleet` on a free port with its logs in `tmp_path`; every process and session is stopped after
    the test, also when it fails."""
    with running_fleet(tmp_path) as f:
        yield f
