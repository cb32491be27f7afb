"""Where the tests find their files: the project root, the test data, and the reference maps.

The reference maps (MovingAI grids with scenarios, ROS map_server maps) are third-party data that the
project does not ship. `EDGEFLEET_MAPS` names their folder; without it the tests look for a `shared/maps`
folder beside the checkout. Tests that need them carry `needs_maps`: when the maps are absent the run says
so in one line of its summary (tests/conftest.py) instead of one skip line per test.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
MAPS = Path(os.environ.get("EDGEFLEET_MAPS", str(ROOT.parent / "shared" / "maps"))).resolve()
MOVINGAI = MAPS / "movingai"
MAPS_PRESENT = (MOVINGAI / "random-32-32-10.map").is_file()
MAPS_MISSING = f"the reference maps are not at {MAPS} (set EDGEFLEET_MAPS to their folder)"

needs_maps = pytest.mark.skipif(not MAPS_PRESENT, reason=MAPS_MISSING)
