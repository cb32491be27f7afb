"""The edge's durable state: one file holding the fused map, every robot's goal and route and the task
generator's position, so an edge restarted after a crash resumes where it was.

File layout: a 24-byte header, then the payload (an `EdgeState` as MessagePack). Schema 2 added the
sightings marks (which sightings the saved map holds), schema 3 the records of the robots' earlier runs
in them; schema 1 and 2 files still load, without those.

    magic     8 bytes   b"EFSTATE\\n"
    schema    u16 LE    SCHEMA_VERSION of the payload
    flags     u16 LE    0
    length    u64 LE    payload bytes
    crc32     u32 LE    zlib.crc32 of the payload

`save_state` writes atomically (a temporary file in the same directory, fsync, rename, fsync of the
directory): a reader sees the old file or the new one, never a mix. `load_state` checks every header
field and the checksum and decodes strictly; anything wrong raises `StateFileError` naming the file and
the fault; a damaged file is never loaded in part.
"""

from __future__ import annotations

import contextlib
import os
import struct
import time
import zlib
from pathlib import Path
from typing import BinaryIO

import msgspec

from edge_server.fusion.state import FusionState
from edge_server.ledger_record import SightingMark
from edge_server.tasks import TaskState
from shared.messages import Goal

MAGIC = b"EFSTATE\n"
SCHEMA_VERSION = 3
READABLE_SCHEMAS = (1, 2, 3)
"""Version 1 files (no sightings marks) still load: the edge takes every sighting again, as it did;
version 2 files (marks without the earlier runs' records) load with empty ones."""
_HEADER = struct.Struct("<8sHHQI")
HEADER_BYTES = _HEADER.size  # 24
MAX_STATE_BYTES = 1 << 30


class StateFileError(Exception):
    """A state file that cannot be loaded: truncated, corrupt, of another format or schema version."""

    def __init__(self, path: Path, why: str) -> None:
        super().__init__(f"{path}: {why}")
        self.path = path
        self.why = why


class PlanState(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """One robot's goal and route (edge_server.routes.RobotPlan, the durable part)."""

    robot_id: str
    radius_m: float
    goal: Goal | None = None
    waypoints: list[tuple[float, float]] | None = None  # the current route, metres in the map frame
    route_goal_id: str = ""
    route_map_version: int = 0
    seq: int = 0  # of the last route sent
    goal_reached_ns: int = 0
    goals_reached: int = 0
    pending: str | None = None  # a ReplanReason value


class EdgeState(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Everything an edge resumes from (module docstring for the file around it)."""

    edge_id: str
    fleet: str
    term: int
    saved_ns: int
    fusion: FusionState
    plans: list[PlanState] = []
    tasks: TaskState = TaskState()
    schema: int = SCHEMA_VERSION
    sightings: dict[str, SightingMark] = {}  # the sightings the fused map holds (edge_server.ledger)


_ENCODER = msgspec.msgpack.Encoder()
_DECODER = msgspec.msgpack.Decoder(EdgeState)


def encode_state(state: EdgeState) -> bytes:
    """The whole file's bytes for `state`: header + payload."""
    payload = _ENCODER.encode(state)
    return _HEADER.pack(MAGIC, SCHEMA_VERSION, 0, len(payload), zlib.crc32(payload)) + payload


def decode_state(data: bytes, path: Path) -> EdgeState:
    """The `EdgeState` in a file's bytes `data`; raises StateFileError saying what is wrong."""
    if len(data) < HEADER_BYTES:
        raise StateFileError(
            path, f"truncated: {len(data)} bytes, shorter than the {HEADER_BYTES}-byte header"
        )
    magic, schema, _flags, length, crc = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise StateFileError(path, f"not an edgefleet state file (magic {magic!r}, expected {MAGIC!r})")
    if schema not in READABLE_SCHEMAS:
        raise StateFileError(
            path, f"schema version {schema}; this edge reads versions {', '.join(map(str, READABLE_SCHEMAS))}"
        )
    payload = data[HEADER_BYTES:]
    if len(payload) < length:
        raise StateFileError(path, f"truncated: payload of {len(payload)} bytes, the header says {length}")
    if len(payload) > length:
        raise StateFileError(path, f"{len(payload) - length} bytes after the {length}-byte payload")
    if zlib.crc32(payload) != crc:
        raise StateFileError(
            path, f"checksum mismatch (crc32 {zlib.crc32(payload):#010x}, header {crc:#010x})"
        )
    try:
        state = _DECODER.decode(payload)
    except msgspec.DecodeError as err:  # a valid checksum over a payload this schema does not describe
        raise StateFileError(path, f"payload does not decode: {err}") from None
    if state.schema != schema:
        raise StateFileError(path, f"payload schema version {state.schema}, header {schema}")
    return state


def _write_all(f: BinaryIO, data: bytes) -> None:
    """Write `data` to `f` (its own function so that tests can make a write fail midway)."""
    f.write(data)


def save_state(path: Path, state: EdgeState) -> None:
    """Write `state` to `path` atomically and durably; on any error the previous file is left intact
    (and the temporary file removed) and the error propagates."""
    path = Path(path)
    data = encode_state(state)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            _write_all(f, data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself survives a crash
    finally:
        os.close(dir_fd)


def load_state(path: Path) -> EdgeState:
    """The state saved in `path`. Raises FileNotFoundError when there is none, StateFileError when the
    file is damaged or not one of ours (never a partial load)."""
    path = Path(path)
    size = path.stat().st_size
    if size > MAX_STATE_BYTES:
        raise StateFileError(path, f"{size} bytes, more than the {MAX_STATE_BYTES} a state file may hold")
    return decode_state(path.read_bytes(), path)


def set_aside(path: Path, *, now_ns: int | None = None) -> Path:
    """Rename a bad state file to `<path>.corrupt-<ms>` (kept for inspection); returns the new path."""
    stamp_ms = (time.time_ns() if now_ns is None else now_ns) // 1_000_000
    aside = path.with_name(f"{path.name}.corrupt-{stamp_ms}")
    os.replace(path, aside)
    return aside


__all__ = [
    "HEADER_BYTES",
    "MAGIC",
    "READABLE_SCHEMAS",
    "SCHEMA_VERSION",
    "EdgeState",
    "PlanState",
    "StateFileError",
    "TaskState",
    "decode_state",
    "encode_state",
    "load_state",
    "save_state",
    "set_aside",
]
