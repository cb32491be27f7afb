"""A simulated range scan for the fusion tests: the sightings a robot at a point would send."""

from __future__ import annotations

import math

import numpy as np

from shared.geometry import ConvexPolygon
from shared.messages import Sightings

BOX = ConvexPolygon.rectangle(5.0, 5.0, 6.0, 6.0)  # hidden: cols/rows 20..23 at 0.25 m


def simulated_scan(
    origin: tuple[float, float],
    *,
    obstacles: tuple[ConvexPolygon, ...] = (BOX,),
    stamp_ns: int = 0,
    seq: int = 0,
    range_m: float = 3.5,
    n_beams: int = 90,
    angles: np.ndarray | None = None,
) -> Sightings:
    """A simulated range scan from `origin` against `obstacles`."""
    ang = np.linspace(-math.pi, math.pi, n_beams, endpoint=False) if angles is None else angles
    dist = np.full(len(ang), np.inf)
    for ob in obstacles:
        dist = np.minimum(dist, ob.ray_cast(origin, ang, range_m))
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    hit = np.isfinite(dist)
    o = np.asarray(origin)
    hits = o + d[hit] * dist[hit][:, None]
    free = o + d[~hit] * range_m
    return Sightings(
        robot_id="r1",
        seq=seq,
        stamp_ns=stamp_ns,
        origin_x_m=origin[0],
        origin_y_m=origin[1],
        hits=[tuple(p) for p in hits.tolist()],
        free_ends=[tuple(p) for p in free.tolist()],
    )
