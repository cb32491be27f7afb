"""The parameters of the fused map's evidence model (edge_server.fusion.occupancy says what they mean)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FusionConfig:
    """Parameters of the evidence model (edge_server.fusion.occupancy). Log-odds are natural-log odds."""

    resolution_m: float | None = None
    """Cell size of the fused grid; None: the base map's."""
    hit_logodds: float = 0.85
    miss_logodds: float = -0.4
    min_logodds: float = -2.0
    max_logodds: float = 3.5
    occupied_logodds: float = 1.5
    """L at or above which a cell counts as occupied (two hits with the defaults)."""
    release_logodds: float = 0.75
    """L below which an occupied cell stops counting (hysteresis: a cell near the threshold, seen now and
    then from afar, does not flip with every sighting and make a new map version each time)."""
    decay_logodds_per_s: float = 0.2
    """Linear decay of |L| towards 0; 0 turns decay off."""
    max_ray_length_m: float = 10.0
    """Beams are cut to this length; a hit beyond it gives free evidence up to the cut only."""
    tile_cells: int = 16
    """Side of the tiles the discovered rectangles are kept in."""

    def __post_init__(self) -> None:
        if self.resolution_m is not None and not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution_m must be a positive number or None, got {self.resolution_m}")
        if not self.hit_logodds > 0:
            raise ValueError(f"hit_logodds must be > 0, got {self.hit_logodds}")
        if not self.miss_logodds < 0:
            raise ValueError(f"miss_logodds must be < 0, got {self.miss_logodds}")
        if not self.min_logodds < 0 < self.occupied_logodds <= self.max_logodds:
            raise ValueError(
                "need min_logodds < 0 < occupied_logodds <= max_logodds, got "
                f"{self.min_logodds}, {self.occupied_logodds}, {self.max_logodds}"
            )
        if not 0 < self.release_logodds <= self.occupied_logodds:
            raise ValueError(
                f"need 0 < release_logodds <= occupied_logodds, got {self.release_logodds}, "
                f"{self.occupied_logodds}"
            )
        if not (math.isfinite(self.decay_logodds_per_s) and self.decay_logodds_per_s >= 0):
            raise ValueError(f"decay_logodds_per_s must be >= 0, got {self.decay_logodds_per_s}")
        if not (math.isfinite(self.max_ray_length_m) and self.max_ray_length_m > 0):
            raise ValueError(f"max_ray_length_m must be > 0, got {self.max_ray_length_m}")
        if self.tile_cells < 1:
            raise ValueError(f"tile_cells must be >= 1, got {self.tile_cells}")

    def seconds_to_clear(self) -> float:
        """Seconds of decay that take a saturated, unconfirmed cell below the release threshold."""
        if self.decay_logodds_per_s == 0:
            return math.inf
        return (self.max_logodds - self.release_logodds) / self.decay_logodds_per_s


__all__ = ["FusionConfig"]
