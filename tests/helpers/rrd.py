"""Reading .rrd files back with rerun's own reader (``rerun.chunk.RrdReader``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def rrd_chunks(rrd: Path, kind: str = "recording") -> dict[str, list[Any]]:
    """Record batches by entity of the recording (or blueprint) in an .rrd, by rerun's reader."""
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    (store,) = reader.recordings() if kind == "recording" else reader.blueprints()
    out: dict[str, list[Any]] = {}
    for chunk in reader.stream(store=store):
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def column(batches: list[Any], name: str) -> list[Any]:
    """The values of component ``name``, every row's batch of instances one after the other."""
    rows = [v for b in batches if name in b.schema.names for v in b.column(name).to_pylist()]
    return [value for row in rows for value in row]
