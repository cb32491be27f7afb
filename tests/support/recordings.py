"""Reading a Rerun recording back in a test: every entity's logged columns, in time order."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import pyarrow as pa
from rerun.chunk import RrdReader


def read_rrd(path: Path) -> dict[str, dict[str, list[Any]]]:
    """entity path -> column name -> the values of every row logged there (all chunks, time order)."""
    rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        columns = {
            # Nanosecond timestamps do not fit datetime: read them as ints (ns since the epoch).
            field.name: (col.cast(pa.int64()) if pa.types.is_timestamp(field.type) else col).to_pylist()
            for field, col in zip(batch.schema, batch.columns, strict=True)
        }
        rows[chunk.entity_path].extend(
            {name: values[i] for name, values in columns.items()} for i in range(batch.num_rows)
        )
    out: dict[str, dict[str, list[Any]]] = {}
    for entity, entity_rows in rows.items():
        entity_rows.sort(key=lambda r: (r.get("time") is not None, r.get("time") or 0))
        names = dict.fromkeys(name for r in entity_rows for name in r)
        out[entity] = {name: [r.get(name) for r in entity_rows] for name in names}
    return out
