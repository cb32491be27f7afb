"""Map fusion on the edge: every robot's sightings fused into one versioned occupancy map, with the
obstacles it discovered (not on the base map) kept as rectangles, derived incrementally per tile."""

from edge_server.fusion.config import FusionConfig
from edge_server.fusion.occupancy import FusedMap, MapChange
from edge_server.fusion.raycast import segment_cells
from edge_server.fusion.state import FusionState
from edge_server.fusion.tiles import TiledRectangles

__all__ = ["FusedMap", "FusionConfig", "FusionState", "MapChange", "TiledRectangles", "segment_cells"]
