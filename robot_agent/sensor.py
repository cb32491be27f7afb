"""A simulated planar range sensor (a 2-D lidar) on the robot centre, and the conversion of one scan into
the `Sightings` message the robot sends to the edge for map fusion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robot_agent.world import SimWorld
from shared.messages import Sightings

FloatArray = npt.NDArray[np.float64]

_MM = 3  # decimals of a metre kept on the wire


@dataclass(frozen=True)
class RangeSensor:
    """Beam layout and noise of the sensor (SI units); holds its own random generator.

    beams: K beams spread over fov_rad, centred on the heading (a full circle when fov_rad = 2π).
    max_range_m: a beam that hits nothing reports this range. noise_m: σ of Gaussian range noise.
    """

    beams: int = 64
    fov_rad: float = 2.0 * math.pi
    max_range_m: float = 5.0
    noise_m: float = 0.01
    seed: int | None = None
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)
    _angles: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.beams < 1:
            raise ValueError(f"beams must be >= 1, got {self.beams}")
        if not 0.0 < self.fov_rad <= 2.0 * math.pi:
            raise ValueError(f"fov_rad must be in (0, 2π], got {self.fov_rad}")
        if not (math.isfinite(self.max_range_m) and self.max_range_m > 0.0):
            raise ValueError(f"max_range_m must be finite and > 0, got {self.max_range_m}")
        if not (math.isfinite(self.noise_m) and self.noise_m >= 0.0):
            raise ValueError(f"noise_m must be finite and >= 0, got {self.noise_m}")
        object.__setattr__(self, "_rng", np.random.default_rng(self.seed))
        if self.fov_rad >= 2.0 * math.pi - 1e-12:
            angles = np.linspace(-math.pi, math.pi, self.beams, endpoint=False)
        elif self.beams == 1:
            angles = np.zeros(1)
        else:
            angles = np.linspace(-0.5 * self.fov_rad, 0.5 * self.fov_rad, self.beams)
        angles.flags.writeable = False
        object.__setattr__(self, "_angles", angles)

    @property
    def angles_rel_rad(self) -> FloatArray:
        """(K,) beam angles relative to the heading, in [-fov/2, fov/2] ([-π, π) for a full circle);
        read-only, computed once."""
        return self._angles

    def scan(
        self, world: SimWorld, x_m: float, y_m: float, theta_rad: float
    ) -> tuple[FloatArray, FloatArray]:
        """One scan from the pose: (angles_rel (K,) rad, ranges (K,) m).

        Ranges carry Gaussian noise and are clipped to [0, max_range_m]; a beam that hits nothing
        reports max_range_m exactly.
        """
        angles_rel = self.angles_rel_rad
        true_m = world.ray_cast((x_m, y_m), theta_rad + angles_rel, self.max_range_m)
        hit = np.isfinite(true_m)
        noise = self.noise_m * self._rng.standard_normal(len(true_m)) if self.noise_m > 0.0 else 0.0
        # clipped to [0, max_range_m] (np.clip's own overhead is several times that of the two ufuncs)
        noisy = np.minimum(np.maximum(true_m + noise, 0.0), self.max_range_m)
        ranges = np.where(hit, noisy, self.max_range_m)
        return angles_rel, ranges

    def to_sightings(
        self,
        robot_id: str,
        seq: int,
        stamp_ns: int,
        x_m: float,
        y_m: float,
        theta_rad: float,
        angles_rel: npt.ArrayLike,
        ranges: npt.ArrayLike,
    ) -> Sightings:
        """The scan as map-frame evidence: `hits` are the end points of beams shorter than max_range_m
        (obstacle surface points), `free_ends` the end points of the others (at max_range_m); the
        origin is the sensor position. Coordinates are rounded to the millimetre.

        angles_rel, ranges: (K,) as returned by `scan`.
        """
        a = np.asarray(angles_rel, dtype=np.float64).reshape(-1) + theta_rad
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        if a.shape != r.shape:
            raise ValueError(f"angles {a.shape} and ranges {r.shape} differ in shape")
        hit = r < self.max_range_m
        r_end = np.where(hit, r, self.max_range_m)
        pts = np.round(np.stack([x_m + r_end * np.cos(a), y_m + r_end * np.sin(a)], axis=1), _MM)
        return Sightings(
            robot_id=robot_id,
            seq=seq,
            stamp_ns=stamp_ns,
            origin_x_m=round(float(x_m), _MM),
            origin_y_m=round(float(y_m), _MM),
            hits=[(float(px), float(py)) for px, py in pts[hit]],
            free_ends=[(float(px), float(py)) for px, py in pts[~hit]],
        )


__all__ = ["RangeSensor"]
