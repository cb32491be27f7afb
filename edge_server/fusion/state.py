"""The fused map's durable state (`FusionState`, saved in the edge's state file by edge_server.persist)
and the checks a state passes before a map takes it (`unpack_state`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
import numpy.typing as npt

from edge_server.fusion.frame import GridFrame


class FusionState(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """What a `FusedMap` needs to resume where it was (`FusedMap.export_state` / `restore_state`).

    Grids are row-major over (height, width): `logodds` float32 little-endian bytes, `discovered` the
    bit-packed (np.packbits) discovered mask; `changed_cells` / `changed_versions` the cells whose value
    last changed after version 1 and that version (the rest are 1), so deltas keep working.
    """

    width: int
    height: int
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    version: int
    logodds: bytes
    discovered: bytes
    changed_cells: list[int] = []
    changed_versions: list[int] = []
    clock_ns: int | None = None
    last_update_ns: int = 0
    last_change_cause_ns: int = 0
    last_received_ns: int = 0


@dataclass(frozen=True)
class UnpackedState:
    """A checked `FusionState`'s grids as arrays: (H, W) log-odds and discovered bits, and the cells
    (flat indexes) whose version is not 1 with their versions."""

    logodds: npt.NDArray[np.float32]
    discovered: npt.NDArray[np.bool_]
    cells: npt.NDArray[np.int64]
    versions: npt.NDArray[np.int64]


def unpack_state(state: FusionState, frame: GridFrame) -> UnpackedState:
    """`state`'s grids, checked against the map's `frame`; raises ValueError when it is for another grid
    or is inconsistent."""
    n = frame.width * frame.height
    if (state.width, state.height) != (frame.width, frame.height) or not (
        math.isclose(state.resolution_m, frame.resolution_m)
        and math.isclose(state.origin_x_m, frame.origin_x_m, abs_tol=1e-9)
        and math.isclose(state.origin_y_m, frame.origin_y_m, abs_tol=1e-9)
    ):
        raise ValueError(
            f"fusion state is for a {state.width}x{state.height} grid of {state.resolution_m} m at "
            f"({state.origin_x_m}, {state.origin_y_m}); this map is {frame.width}x{frame.height} of "
            f"{frame.resolution_m} m at ({frame.origin_x_m}, {frame.origin_y_m})"
        )
    if len(state.logodds) != 4 * n or len(state.discovered) != (n + 7) // 8:
        raise ValueError(
            f"fusion state grids hold {len(state.logodds)} and {len(state.discovered)} bytes, "
            f"expected {4 * n} and {(n + 7) // 8}"
        )
    if state.version < 1:
        raise ValueError(f"fusion state version must be >= 1, got {state.version}")
    logodds = np.frombuffer(state.logodds, dtype="<f4").astype(np.float32).reshape(frame.height, -1)
    if not np.isfinite(logodds).all():
        raise ValueError("fusion state log-odds are not all finite")
    cells = np.asarray(state.changed_cells, dtype=np.int64)
    versions = np.asarray(state.changed_versions, dtype=np.int64)
    if len(cells) != len(versions) or ((cells < 0) | (cells >= n)).any():
        raise ValueError("fusion state cell versions are inconsistent")
    if ((versions < 1) | (versions > state.version)).any():
        raise ValueError(f"fusion state cell versions lie outside [1, {state.version}]")
    bits = np.unpackbits(np.frombuffer(state.discovered, dtype=np.uint8), count=n)
    return UnpackedState(logodds, bits.astype(bool).reshape(frame.height, frame.width), cells, versions)


__all__ = ["FusionState", "UnpackedState", "unpack_state"]
