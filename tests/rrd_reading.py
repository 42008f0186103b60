"""Reading a rerun recording back in tests: the latest value of each entity's components, and the times."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
from rerun.chunk import RrdReader


def chunks(path: Path) -> Iterator[Any]:
    yield from RrdReader(str(path)).stream().to_chunks()


def rows(path: Path, entity: str) -> list[dict[str, Any]]:
    """Every row logged at ``entity``, in logging order, as {column: value} (None where a row lacks it)."""
    found: list[dict[str, Any]] = []
    for chunk in chunks(path):
        if str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        columns = {name: _values(batch.column(name)) for name in batch.schema.names}
        found.extend({name: values[i] for name, values in columns.items()} for i in range(batch.num_rows))
    return sorted(found, key=lambda r: bytes(r.get("rerun.controls.RowId") or b""))  # row ids grow with time


def latest(path: Path, entity: str) -> dict[str, Any]:
    """The latest value of each component logged at ``entity`` (what the viewer shows at the end)."""
    merged: dict[str, Any] = {}
    for row in rows(path, entity):
        merged.update({k: v for k, v in row.items() if v is not None})
    return merged


def _values(column: Any) -> list[Any]:
    """Times (durations, timestamps) as integer nanoseconds; everything else as Python values."""
    if pa.types.is_temporal(column.type):
        return list(column.cast(pa.int64()).to_pylist())
    return list(column.to_pylist())


def seconds(nanoseconds: int) -> float:
    return nanoseconds / 1e9


def entities(path: Path) -> set[str]:
    return {str(c.entity_path) for c in chunks(path)}


def one(value: Any) -> Any:
    """A component batch of one element (rerun stores every component as a list)."""
    assert isinstance(value, list) and len(value) == 1, value
    return value[0]


def tie_entities(path: Path) -> dict[int, dict[str, Any]]:
    """The latest components of each tie a job logged (``/world/ties/<id>``), by crossing id."""
    return {int(p.rsplit("/", 1)[1]): latest(path, p) for p in entities(path)
            if p.startswith("/world/ties/") and p.count("/") == 3}
