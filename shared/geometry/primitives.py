"""The numeric kernels behind the shapes' collision queries: point and segment distances, Cyrus–Beck
clipping against half-planes, and ray–disc intersection, on numpy arrays in metres."""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.float64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]


def as_points(points: npt.ArrayLike, name: str = "points") -> FloatArray:
    """(N, 2) float64 copy-free view of `points`; a single (2,) point becomes (1, 2)."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.shape == (2,):
        arr = arr.reshape(1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    return arr


def as_point(point: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(point, dtype=np.float64)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {arr.shape}")
    return arr


def directions(angles_rad: npt.ArrayLike) -> FloatArray:
    """(K,) angles -> (K, 2) unit direction vectors."""
    ang = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)


def check_range(max_range_m: float) -> None:
    if not max_range_m >= 0:
        raise ValueError(f"max_range_m must be >= 0, got {max_range_m}")


def point_segment_distance(points: FloatArray, starts: FloatArray, ends: FloatArray) -> FloatArray:
    """Distance of every point to every segment: points (N, 2), segments (E, 2) -> (N, E) metres."""
    d = ends - starts  # (E, 2)
    dd = np.einsum("ij,ij->i", d, d)  # (E,)
    rel = points[:, None, :] - starts[None, :, :]  # (N, E, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dd > 0, np.einsum("nej,ej->ne", rel, d) / dd, 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = starts[None, :, :] + t[..., None] * d[None, :, :]
    return np.asarray(np.linalg.norm(points[:, None, :] - closest, axis=2), dtype=np.float64)


def clip_open(f0: FloatArray, g: FloatArray) -> BoolArray:
    """Whether {t ∈ [0, 1] : f0 + t·g < 0 for every row} is non-empty (Cyrus–Beck, open half-planes).

    f0, g: (..., E) values of the half-plane functions at the segment start and their change along the
    segment. Returns (...,) bool.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = -f0 / g
    lo = np.max(np.where(g < 0, ratio, -np.inf), axis=-1)
    hi = np.min(np.where(g > 0, ratio, np.inf), axis=-1)
    parallel_ok = np.all(np.where(g == 0, f0 < 0, True), axis=-1)
    return np.asarray(parallel_ok & (lo < hi) & (lo < 1.0) & (hi > 0.0), dtype=np.bool_)


def clip_closed_entry(f0: FloatArray, g: FloatArray, max_t: float, *, axis: int = -1) -> FloatArray:
    """Smallest t ∈ [0, max_t] with f0 + t·g <= 0 for every row, or inf (closed half-planes).

    f0: (..., E) half-plane values at the ray origin, g: (..., E) their rate along a unit direction (the
    rows along `axis`: a leading axis reduces much faster in numpy than a short trailing one).
    Returns (...,) distances in the units of t.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = -f0 / g
    enter = np.maximum(np.max(np.where(g < 0, ratio, -np.inf), axis=axis), 0.0)
    leave = np.minimum(np.min(np.where(g > 0, ratio, np.inf), axis=axis), max_t)
    parallel_ok = np.all(np.where(g == 0, f0 <= 0, True), axis=axis)
    hit = parallel_ok & (enter <= leave)
    return np.asarray(np.where(hit, enter, np.inf), dtype=np.float64)


def circle_ray(rel: FloatArray, d: FloatArray, radius: FloatArray, max_t: float) -> FloatArray:
    """Distance along unit directions d (..., 2) from points at `rel` (..., 2) relative to circle centres
    to the closed discs of `radius` (...); 0 from inside, inf when the disc lies beyond `max_t` or
    misses. The leading shapes broadcast (rays × circles in one call)."""
    return circle_ray_xy(rel[..., 0], rel[..., 1], d[..., 0], d[..., 1], radius, max_t)


def circle_ray_xy(
    rel_x: FloatArray,
    rel_y: FloatArray,
    dir_x: FloatArray,
    dir_y: FloatArray,
    radius: FloatArray,
    max_t: float,
) -> FloatArray:
    """`circle_ray` with the coordinates as separate arrays, which broadcast: (C, 1) centres against
    (K,) directions give a (C, K) plane that reduces fast over its leading axis."""
    b = dir_x * rel_x + dir_y * rel_y
    cc = rel_x**2 + rel_y**2 - radius**2
    disc = b * b - cc
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0) & (t >= 0) & (t <= max_t)
    return np.asarray(np.where(cc <= 0, 0.0, np.where(hit, t, np.inf)), dtype=np.float64)
